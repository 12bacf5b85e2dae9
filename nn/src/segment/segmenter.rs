//! Segmenters: our net from a shipped model directory, or a user's TorchScript module.

use std::path::{Path, PathBuf};

use image::RgbImage;
use semlink_rgbd::DepthImage;
use tch::nn::ModuleT;
use tch::{CModule, Device, IValue, Tensor};

use super::input::{frame_input, InputLayout};
use super::label_map::LabelMap;
use super::manifest::SegModelManifest;
use super::net::SctNet;
use crate::classes::ClassList;
use crate::{NnError, NnResult};

/// Per-frame segmentation, as the segmentation thread runs it.
pub trait Segmenter: Send {
    fn classes(&self) -> &ClassList;

    /// Class distribution per pixel at `out_width` x `out_height`.
    fn segment(
        &self,
        rgb: &RgbImage,
        depth: Option<(&DepthImage, f32)>,
        out_width: u32,
        out_height: u32,
    ) -> NnResult<LabelMap>;
}

/// Our SCTNet-style net with shipped weights.
#[derive(Debug)]
pub struct SctNetSegmenter {
    // Keeps the weights alive; the net holds references into it.
    _vs: tch::nn::VarStore,
    net: SctNet,
    manifest: SegModelManifest,
    classes: ClassList,
}

impl SctNetSegmenter {
    /// Loads `DIR/manifest.json` and the weights it names, refusing a hash mismatch.
    pub fn load(dir: &Path) -> NnResult<Self> {
        let manifest = SegModelManifest::read(dir)?;
        let weights = manifest.verified_weights(dir)?;
        let mut vs = tch::nn::VarStore::new(Device::Cpu);
        let net = SctNet::new(&vs.root(), manifest.config);
        vs.load(&weights).map_err(|e| NnError::torch(&weights, e))?;
        let classes = manifest.class_list()?;
        Ok(Self {
            _vs: vs,
            net,
            manifest,
            classes,
        })
    }

    pub fn manifest(&self) -> &SegModelManifest {
        &self.manifest
    }

    pub fn net(&self) -> &SctNet {
        &self.net
    }
}

impl Segmenter for SctNetSegmenter {
    fn classes(&self) -> &ClassList {
        &self.classes
    }

    fn segment(
        &self,
        rgb: &RgbImage,
        depth: Option<(&DepthImage, f32)>,
        out_width: u32,
        out_height: u32,
    ) -> NnResult<LabelMap> {
        let m = &self.manifest;
        let x = frame_input(
            rgb,
            depth,
            InputLayout::RgbdNormalized,
            m.input_width,
            m.input_height,
        )?;
        let logits = tch::no_grad(|| self.net.forward_t(&x, false));
        LabelMap::from_logits(&logits, out_width, out_height)
    }
}

/// A user's TorchScript module: takes `[1, 3, H, W]` RGB in [0, 1] (or RGB + depth when
/// `with_depth`, as ours) and returns logits `[1, C, h, w]`, alone, first in a tuple, or
/// under `"out"` in a dict (torchvision's convention).
#[derive(Debug)]
pub struct TorchScriptSegmenter {
    module: CModule,
    classes: ClassList,
    layout: InputLayout,
    input_width: u32,
    input_height: u32,
    path: PathBuf,
}

impl TorchScriptSegmenter {
    pub fn load(
        module_path: &Path,
        classes: ClassList,
        with_depth: bool,
        input_width: u32,
        input_height: u32,
    ) -> NnResult<Self> {
        let mut module = CModule::load_on_device(module_path, Device::Cpu)
            .map_err(|e| NnError::torch(module_path, e))?;
        module.set_eval();
        let layout = if with_depth {
            InputLayout::RgbdNormalized
        } else {
            InputLayout::Rgb01
        };
        Ok(Self {
            module,
            classes,
            layout,
            input_width,
            input_height,
            path: module_path.to_path_buf(),
        })
    }

    fn logits(&self, out: IValue) -> NnResult<Tensor> {
        match out {
            IValue::Tensor(t) => Ok(t),
            IValue::Tuple(v) | IValue::GenericList(v) if !v.is_empty() => {
                let first = v
                    .into_iter()
                    .next()
                    .ok_or_else(|| self.bad_output("empty"))?;
                self.logits(first)
            }
            IValue::TensorList(v) if !v.is_empty() => {
                v.into_iter().next().ok_or_else(|| self.bad_output("empty"))
            }
            IValue::GenericDict(entries) => entries
                .into_iter()
                .find(|(k, _)| matches!(k, IValue::String(s) if s == "out"))
                .ok_or_else(|| self.bad_output("a dict without \"out\""))
                .and_then(|(_, v)| self.logits(v)),
            other => Err(self.bad_output(&format!("{other:?}"))),
        }
    }

    fn bad_output(&self, what: &str) -> NnError {
        NnError::Shape(format!(
            "{} returned {what}, expected logits [1, classes, H, W]",
            self.path.display()
        ))
    }
}

impl Segmenter for TorchScriptSegmenter {
    fn classes(&self) -> &ClassList {
        &self.classes
    }

    fn segment(
        &self,
        rgb: &RgbImage,
        depth: Option<(&DepthImage, f32)>,
        out_width: u32,
        out_height: u32,
    ) -> NnResult<LabelMap> {
        let x = frame_input(rgb, depth, self.layout, self.input_width, self.input_height)?;
        let out = tch::no_grad(|| self.module.forward_is(&[IValue::Tensor(x)]))
            .map_err(|e| NnError::torch(&self.path, e))?;
        let logits = self.logits(out)?;
        let map = LabelMap::from_logits(&logits, out_width, out_height)?;
        if map.classes() != self.classes.len() {
            return Err(NnError::Shape(format!(
                "{} gives {} classes but its class list has {}",
                self.path.display(),
                map.classes(),
                self.classes.len()
            )));
        }
        Ok(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::classes::SemanticClass;
    use crate::segment::net::SctNetConfig;
    use tch::nn::ModuleT;

    fn classes(n: usize) -> ClassList {
        ClassList::new(
            (0..n)
                .map(|i| SemanticClass {
                    name: format!("c{i}"),
                    color: [i as u8, 0, 0],
                })
                .collect(),
        )
        .expect("classes")
    }

    /// A module traced here from our net loads through the TorchScript path and gives the
    /// same distribution as the net itself.
    #[test]
    fn traced_module_loads_and_matches_the_net() {
        tch::manual_seed(3);
        let mut vs = tch::nn::VarStore::new(Device::Cpu);
        let cfg = SctNetConfig {
            in_channels: 4,
            num_classes: 5,
            width: 8,
        };
        let net = SctNet::new(&vs.root(), cfg);
        // Traced weights become constants, which must not require grad.
        vs.freeze();
        let example = Tensor::randn([1, 4, 96, 128], tch::kind::FLOAT_CPU);
        let mut closure = |x: &[Tensor]| vec![net.forward_t(&x[0], false)];
        let traced = CModule::create_by_tracing("SctNet", "forward", &[example], &mut closure)
            .expect("trace");
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("sctnet.pt");
        traced.save(&path).expect("save");

        let seg = TorchScriptSegmenter::load(&path, classes(5), true, 128, 96).expect("load");
        let rgb = RgbImage::from_fn(160, 120, |x, y| image::Rgb([x as u8, y as u8, 90]));
        let depth = DepthImage::from_fn(160, 120, |x, _| image::Luma([4000 + x as u16 * 10]));
        let got = seg
            .segment(&rgb, Some((&depth, 5000.0)), 40, 30)
            .expect("segment");
        let x = frame_input(
            &rgb,
            Some((&depth, 5000.0)),
            InputLayout::RgbdNormalized,
            128,
            96,
        )
        .expect("input");
        let want =
            LabelMap::from_logits(&tch::no_grad(|| net.forward_t(&x, false)), 40, 30).expect("map");
        assert_eq!(got.classes(), 5);
        for y in 0..30 {
            for x in 0..40 {
                for (a, b) in got.probs_at(x, y).iter().zip(want.probs_at(x, y)) {
                    assert!((a - b).abs() < 1e-5, "{a} vs {b} at {x},{y}");
                }
            }
        }
        // A class list that does not fit the module's output is refused, not mislabelled.
        let wrong = TorchScriptSegmenter::load(&path, classes(3), true, 128, 96).expect("load");
        assert!(wrong.segment(&rgb, Some((&depth, 5000.0)), 40, 30).is_err());
        assert!(TorchScriptSegmenter::load(
            &dir.path().join("missing.pt"),
            classes(5),
            true,
            128,
            96
        )
        .is_err());
    }
}
