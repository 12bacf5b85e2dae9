// semlink-cloud links libtorch (scripts/libtorch.sh puts it in a cache outside the clone):
// an rpath to it lets the binary and its tests start without LD_LIBRARY_PATH.
fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    if let Ok(dir) = std::env::var("LIBTORCH") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}/lib");
    }
}
