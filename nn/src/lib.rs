//! semlink's networks in libtorch (`tch`): what the cloud runs on decoded frames and how
//! it is trained.
//!
//! [`segment`]: the segmentation net, loaders ([`segment::SctNetSegmenter`],
//! [`segment::TorchScriptSegmenter`]), training and mIoU; [`classes`]: class lists;
//! [`plot`]: curves to PNG.

pub mod classes;
pub mod codec;
pub mod error;
pub mod plot;
pub mod segment;
pub mod train_io;

pub use error::{NnError, NnResult};

pub mod prelude {
    pub use crate::classes::{ClassList, SemanticClass};
    pub use crate::error::{NnError, NnResult};
    pub use crate::segment::{LabelMap, Segmenter};
}
