//! Training: data sampling, augmentation, masking, losses and the training loops
//! (teacher with ORR, student with AFKD).

pub mod checkpoint;
pub mod config;
pub mod data;
pub mod distill;
pub mod init;
pub mod logging;
pub mod losses;
pub mod masking;
pub mod optim;
pub mod session;
pub mod trainer;
