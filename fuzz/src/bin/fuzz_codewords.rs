//! AFL++ entry for [`semlink_fuzz::codewords`] (`scripts/fuzz`).

fn main() {
    afl::fuzz!(|data: &[u8]| semlink_fuzz::codewords(data));
}
