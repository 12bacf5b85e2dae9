//! AFL++ entry for [`semlink_fuzz::depth`] (`scripts/fuzz`).

fn main() {
    afl::fuzz!(|data: &[u8]| semlink_fuzz::depth(data));
}
