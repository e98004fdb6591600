//! Benchmarks, metrics, analysis and plots.
//!
//! | module | what it holds |
//! | --- | --- |
//! | [`datasets`] | benchmark readers (UAV123, UAV123@10fps, DTB70, UAVDT, VisDrone2018-SOT, OTB, LaSOT, GOT-10k) |
//! | [`results`] | box and time files (pytracking layout), atomic writes |
//! | [`metrics`] | IoU, centre error, success/precision curves under three protocols |
//! | [`analysis`] | scoring trackers on a benchmark, attribute subsets, JSON |
//! | [`report`] | terminal, CSV, markdown and LaTeX tables |
//! | [`plots`] | success and precision plots (PNG, SVG) |
//! | [`runner`] | running a tracker over a benchmark, parallel across sequences, resumable |

pub mod analysis;
pub mod datasets;
pub mod metrics;
pub mod plots;
pub mod report;
pub mod results;
pub mod runner;
