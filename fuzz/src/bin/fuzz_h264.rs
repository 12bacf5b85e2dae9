//! AFL++ entry for [`semlink_fuzz::h264`] (`scripts/fuzz`).

fn main() {
    afl::fuzz!(|data: &[u8]| semlink_fuzz::h264(data));
}
