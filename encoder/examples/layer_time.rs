//! Where an edge encoder's time goes: each tract node's mean time on one
//! thread for a frame, the slowest first — what told the patch stem apart
//! from the strided ones (tract runs a 3-channel 3x3 stride-2 conv directly,
//! at a third of its matrix products' speed).
//!
//! `cargo run --release -p semlink-encoder --example layer_time -- ENCODER.onnx [WIDTH HEIGHT]`

use std::time::Instant;

use tract_onnx::prelude::*;
use tract_onnx::tract_core::plan::{eval, SimplePlan, SimpleState};

const RUNS: usize = 20;

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let Some(path) = args.next() else {
        anyhow::bail!("usage: layer_time ENCODER.onnx [WIDTH HEIGHT]");
    };
    let width: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(640);
    let height: usize = args.next().map(|a| a.parse()).transpose()?.unwrap_or(480);
    let model = tract_onnx::onnx()
        .model_for_path(&path)?
        .with_input_fact(0, f32::fact([1, 3, height, width]).into())?
        .with_input_fact(1, f32::fact([1, 1]).into())?
        .into_optimized()?;
    let plan = SimplePlan::new(model)?;
    let image = Tensor::zero::<f32>(&[1, 3, height, width])?;
    let snr = Tensor::from(tract_ndarray::Array2::from_elem((1, 1), 20f32));
    let mut seconds = vec![0f64; plan.model().nodes().len()];
    let mut state = SimpleState::new(&plan)?;
    let start = Instant::now();
    for _ in 0..RUNS {
        let inputs = tvec!(image.clone().into_tvalue(), snr.clone().into_tvalue());
        state.run_plan_with_eval(inputs, |session, op_state, node, inputs| {
            let t = Instant::now();
            let out = eval(session, op_state, node, inputs);
            seconds[node.id] += t.elapsed().as_secs_f64();
            out
        })?;
    }
    let per_run = |s: f64| s / RUNS as f64 * 1e3;
    let mut nodes: Vec<_> = plan.model().nodes().iter().collect();
    nodes.sort_by(|a, b| seconds[b.id].total_cmp(&seconds[a.id]));
    println!("{width}x{height}, 1 thread, mean of {RUNS} runs");
    for n in nodes.iter().take_while(|n| per_run(seconds[n.id]) >= 0.1) {
        println!(
            "{:7.2} ms  {:42} {}",
            per_run(seconds[n.id]),
            n.name,
            n.op().name()
        );
    }
    println!("{:7.2} ms  in all", per_run(start.elapsed().as_secs_f64()));
    Ok(())
}
