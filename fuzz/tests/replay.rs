//! Every committed fuzz input runs through its target: the seed corpus and
//! the queue AFL++ kept (`fuzz/corpus/<target>/`) and the cases that once
//! crashed or hung (`fuzz/regressions/<target>/`). What `scripts/fuzz` finds
//! in minutes, CI replays in seconds, without AFL.

use std::path::{Path, PathBuf};

use semlink_fuzz::TARGETS;

fn inputs(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect()
        })
        .unwrap_or_default();
    files.sort();
    files
}

#[test]
fn the_committed_corpus_and_regressions_run_clean() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for (name, target) in TARGETS {
        let corpus = inputs(&root.join("corpus").join(name));
        assert!(
            corpus.len() >= 3,
            "fuzz/corpus/{name}/ holds {} inputs: run scripts/fuzz",
            corpus.len()
        );
        let regressions = inputs(&root.join("regressions").join(name));
        for path in corpus.iter().chain(&regressions) {
            let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            // A panic names the input, so it can be reproduced with the fuzz binary.
            let run = std::panic::catch_unwind(|| target(&bytes));
            assert!(run.is_ok(), "{name}: {} panicked", path.display());
        }
        eprintln!(
            "{name}: {} corpus inputs, {} regressions",
            corpus.len(),
            regressions.len()
        );
    }
}
