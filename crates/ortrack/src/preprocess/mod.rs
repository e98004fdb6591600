//! Crops for the network: `sample_target`, OpenCV-exact bilinear resizing and
//! input normalisation.
