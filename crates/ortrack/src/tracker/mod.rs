//! The online tracker (one-pass evaluation protocol).
