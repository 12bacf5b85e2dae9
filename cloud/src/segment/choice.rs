//! Which segmentation model to run: ours from a model directory, or a user's TorchScript
//! module with its class list.

use std::path::PathBuf;

use semlink_nn::classes::ClassList;
use semlink_nn::segment::{SctNetSegmenter, Segmenter, TorchScriptSegmenter};

use crate::{CloudError, CloudResult};

/// The shipped model, relative to the repository root.
pub const DEFAULT_SEG_MODEL: &str = "models/seg";

#[derive(Debug, Clone, clap::Args)]
pub struct SegmenterChoice {
    /// Our segmentation model: a directory with manifest.json and the weights it names.
    #[arg(long, default_value = DEFAULT_SEG_MODEL)]
    pub seg_model: PathBuf,
    /// Instead, a TorchScript module (input [1,3,H,W] RGB in 0..1, output logits [1,C,h,w]).
    #[arg(long, requires = "classes")]
    pub torchscript: Option<PathBuf>,
    /// The TorchScript module's classes: one `<id> <name> <r> <g> <b>` line per class.
    #[arg(long)]
    pub classes: Option<PathBuf>,
    /// The TorchScript module also takes depth (as our net: 4 channels, normalized).
    #[arg(long)]
    pub torchscript_depth: bool,
    /// Input size the TorchScript module gets, WxH.
    #[arg(long, default_value = "320x240", value_parser = parse_size)]
    pub torchscript_input: (u32, u32),
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s.split_once('x').ok_or("expected WxH, e.g. 320x240")?;
    let w: u32 = w.parse().map_err(|_| format!("bad width `{w}`"))?;
    let h: u32 = h.parse().map_err(|_| format!("bad height `{h}`"))?;
    if w == 0 || h == 0 || w > 4096 || h > 4096 {
        return Err("size must be within 1..=4096".into());
    }
    Ok((w, h))
}

impl SegmenterChoice {
    pub fn load(&self) -> CloudResult<Box<dyn Segmenter>> {
        // One thread per stage: the tracker and the mapper have their own cores.
        tch::set_num_threads(1);
        match (&self.torchscript, &self.classes) {
            (Some(module), Some(classes)) => {
                let classes = ClassList::read(classes).map_err(nn_error)?;
                let (w, h) = self.torchscript_input;
                Ok(Box::new(
                    TorchScriptSegmenter::load(module, classes, self.torchscript_depth, w, h)
                        .map_err(nn_error)?,
                ))
            }
            _ => Ok(Box::new(SctNetSegmenter::load(&self.seg_model).map_err(|e| {
                CloudError::Internal(format!(
                    "segmentation model {}: {e} (pass --seg-model DIR, or --torchscript FILE --classes FILE)",
                    self.seg_model.display()
                ))
            })?)),
        }
    }
}

pub fn nn_error(e: semlink_nn::NnError) -> CloudError {
    CloudError::Internal(e.to_string())
}
