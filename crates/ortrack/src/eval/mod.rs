//! Benchmarks, metrics, analysis and plots.
