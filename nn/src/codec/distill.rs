//! A smaller edge encoder for a trained codec, by distillation: the new model
//! takes every variable of the trained one (the teacher) whose name and shape it
//! shares — codebook, SNR attention, channel coder, decoder, the encoder layers
//! that kept their size — and its encoder first learns to reproduce the
//! teacher's embeddings before the whole codec trains end to end. Trained from
//! scratch, a smaller encoder would also need a decoder and codebook relearnt
//! around it; here the decoder already knows what the codes mean.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use super::config::{CodecConfig, CodecKind};
use super::model::SemanticCodec;
use super::net::CodecNet;
use crate::{NnError, NnResult};

/// The trained model an encoder is distilled from.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Teacher {
    pub model: CodecConfig,
    /// Its `weights.safetensors`.
    pub weights: PathBuf,
    /// Iterations of embedding matching before end-to-end training.
    pub iterations: usize,
}

/// A student keeps its teacher's code, channel and decoder: only the encoder's
/// widths and stem may differ.
pub fn check_compatible(teacher: &CodecConfig, student: &CodecConfig) -> NnResult<()> {
    let rest = |c: &CodecConfig| CodecConfig {
        encoder_widths: None,
        stem_kernel: 5,
        ..*c
    };
    if teacher.kind == CodecKind::DeepJscc || rest(teacher) != rest(student) {
        return Err(NnError::Data(format!(
            "an encoder is distilled only for a VQ codec of the same code, channel and \
             decoder (teacher {teacher:?}, student {student:?})"
        )));
    }
    Ok(())
}

fn no_vq_encoder() -> NnError {
    NnError::Data("Deep-JSCC has no VQ encoder to distil".into())
}

/// The teacher, loaded, in inference mode.
pub struct LoadedTeacher {
    vs: tch::nn::VarStore,
    net: Box<SemanticCodec>,
    pub iterations: usize,
}

impl LoadedTeacher {
    pub fn load(t: &Teacher) -> NnResult<Self> {
        let mut vs = tch::nn::VarStore::new(Device::Cpu);
        let CodecNet::Vq(net) = CodecNet::new(&vs.root(), t.model) else {
            return Err(no_vq_encoder());
        };
        vs.load(&t.weights)
            .map_err(|e| NnError::torch(&t.weights, e))?;
        vs.freeze();
        Ok(Self {
            vs,
            net,
            iterations: t.iterations,
        })
    }

    /// Copies into `student` every variable of the same name and shape; returns
    /// how many it copied and how many of the student's it left fresh.
    pub fn copy_shared(&self, student: &tch::nn::VarStore) -> (usize, usize) {
        let theirs = self.vs.variables();
        let (mut copied, mut fresh) = (0, 0);
        tch::no_grad(|| {
            for (name, mut mine) in student.variables() {
                match theirs.get(&name) {
                    Some(t) if t.size() == mine.size() => {
                        mine.copy_(t);
                        copied += 1;
                    }
                    _ => fresh += 1,
                }
            }
        });
        (copied, fresh)
    }

    /// The distillation loss: the student's encoder embeddings against the
    /// teacher's on the same images, before SNR attention.
    pub fn loss(&self, student: &CodecNet, image: &Tensor) -> NnResult<Tensor> {
        let CodecNet::Vq(s) = student else {
            return Err(no_vq_encoder());
        };
        let target = tch::no_grad(|| self.net.embed(image, false));
        Ok((s.embed(image, true) - target).square().mean(Kind::Float))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::train::tests::{tiny, tiny_set};
    use crate::codec::train::{train, CodecTrainConfig};

    #[test]
    fn a_narrower_encoder_learns_the_teachers_embeddings_and_keeps_its_decoder() {
        let set = tiny_set();
        let bar = indicatif::ProgressBar::hidden();
        let dirs: Vec<_> = (0..2).map(|_| tempfile::tempdir().expect("tmp")).collect();
        let teacher_cfg = tiny(CodecKind::Semantic);
        let (teacher_vs, _, _) =
            train(&set, &set, &teacher_cfg, dirs[0].path(), false, &bar).expect("teacher");
        let weights = dirs[0].path().join("teacher.safetensors");
        teacher_vs.save(&weights).expect("save");
        let student = CodecConfig {
            encoder_widths: Some([4, 4, 8]),
            stem_kernel: 5,
            ..teacher_cfg.model
        };
        // Long enough that the loss's running average (which starts at the
        // first, largest losses) falls clear of the float noise between
        // machines and thread counts: in 30 iterations it once fell only 18 %.
        let cfg = CodecTrainConfig {
            model: student,
            iterations: 60,
            eval_every: 20,
            teacher: Some(Teacher {
                model: teacher_cfg.model,
                weights,
                iterations: 60,
            }),
            ..tiny(CodecKind::Semantic)
        };
        let (vs, _, curve) = train(&set, &set, &cfg, dirs[1].path(), false, &bar).expect("student");
        let (first, last) = (curve[0].loss, curve[curve.len() - 1].loss);
        eprintln!("embedding MSE {first} -> {last}: {:.3}", last / first);
        assert!(last < first * 0.8, "embedding MSE {first} -> {last}");
        // Only the encoder learns while distilling: the decoder is the teacher's.
        let (mine, theirs) = (vs.variables(), teacher_vs.variables());
        for name in ["decoder.up4.weight", "vq.codebook"] {
            let d = (&mine[name] - &theirs[name]).abs().max().double_value(&[]);
            assert_eq!(d, 0.0, "{name} moved by {d}");
        }
        let narrower = mine["encoder.conv1.conv.weight"].size();
        assert_eq!(narrower, [4, 3, 5, 5]);
    }

    #[test]
    fn a_student_of_another_code_is_refused() {
        let teacher = tiny(CodecKind::Semantic).model;
        let fast = CodecConfig {
            encoder_widths: Some([4, 4, 8]),
            stem_kernel: 5,
            ..teacher
        };
        assert!(check_compatible(&teacher, &fast).is_ok());
        for other in [
            CodecConfig {
                codebook_size: 32,
                ..fast
            },
            CodecConfig {
                widths: [4, 4, 8],
                ..fast
            },
            CodecConfig {
                attention: false,
                ..fast
            },
        ] {
            assert!(check_compatible(&teacher, &other).is_err(), "{other:?}");
        }
    }
}
