//! AFL++ entry for [`semlink_fuzz::uplink`] (`scripts/fuzz`).

fn main() {
    afl::fuzz!(|data: &[u8]| semlink_fuzz::uplink(data));
}
