//! Crops for the network: `sample_target`, OpenCV-exact bilinear resizing and
//! input normalisation.

pub mod crop;
pub mod normalize;
pub mod resize;

pub use crop::{sample_target, Crop, CropError, CropGeometry, CropSampler};
pub use normalize::{Normalizer, IMAGENET_MEAN, IMAGENET_STD};
pub use resize::{resize_linear_u8, LinearResizer, ResizeError};
