//! semlink's offline tools, kept out of the service (`semlink-cloud serve` links none
//! of this, nor the simulator): training and evaluating the colour codec
//! ([`codec`]) and the segmentation net ([`segment`]), and timing the octree map
//! against liboctomap ([`bench_octree`]). The binary `semlink-cloud-tools` runs them;
//! `semlink-cloud <tool>` hands over to it, so either name works.

pub mod bench_octree;
pub mod codec;
pub mod segment;
