//! AFL++ entry for [`semlink_fuzz::jpeg`] (`scripts/fuzz`).

fn main() {
    afl::fuzz!(|data: &[u8]| semlink_fuzz::jpeg(data));
}
