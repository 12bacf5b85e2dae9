//! What every training run writes in its working directory: resumable checkpoints
//! (weights + a JSON state) and the curves CSV.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{NnError, NnResult};

pub const CHECKPOINT_WEIGHTS: &str = "checkpoint.safetensors";
pub const CHECKPOINT_STATE: &str = "checkpoint.json";

/// Saves the weights and `state`; written beside and renamed, so that an interrupted
/// save leaves the previous checkpoint.
pub fn save_checkpoint<S: serde::Serialize>(
    vs: &tch::nn::VarStore,
    out: &Path,
    state: &S,
) -> NnResult<()> {
    let tmp = out.join("checkpoint.tmp.safetensors");
    vs.save(&tmp).map_err(|e| NnError::torch(&tmp, e))?;
    let dst = out.join(CHECKPOINT_WEIGHTS);
    std::fs::rename(&tmp, &dst).map_err(|e| NnError::io(&dst, e))?;
    let path = out.join(CHECKPOINT_STATE);
    let text =
        serde_json::to_string_pretty(state).map_err(|e| NnError::invalid(&path, e.to_string()))?;
    std::fs::write(&path, text).map_err(|e| NnError::io(&path, e))
}

/// Loads the checkpoint's weights into `vs` and returns its state.
pub fn load_checkpoint<S: serde::de::DeserializeOwned>(
    vs: &mut tch::nn::VarStore,
    out: &Path,
) -> NnResult<S> {
    let state = read_json(&out.join(CHECKPOINT_STATE))?;
    let weights = out.join(CHECKPOINT_WEIGHTS);
    vs.load(&weights).map_err(|e| NnError::torch(&weights, e))?;
    Ok(state)
}

pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> NnResult<T> {
    let text = std::fs::read(path).map_err(|e| NnError::io(path, e))?;
    serde_json::from_slice(&text).map_err(|e| NnError::invalid(path, e.to_string()))
}

/// `out/curves.csv`, appended to when resuming (the header written once).
pub fn open_curve_csv(out: &Path, header: &str, append: bool) -> NnResult<std::fs::File> {
    let path: PathBuf = out.join("curves.csv");
    let exists = path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(append)
        .write(true)
        .truncate(!append)
        .open(&path)
        .map_err(|e| NnError::io(&path, e))?;
    if !append || !exists {
        writeln!(f, "{header}").map_err(|e| NnError::io(&path, e))?;
    }
    Ok(f)
}
