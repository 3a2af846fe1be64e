//! The lab behind the `nbf` command line: the storage sweep (`nbf bench`),
//! the numerical stress runs (`nbf stress`), the charts and the labelled
//! figures. The engine crate `nbf` computes every frame these score; this
//! crate only runs them in bulk and draws.

pub mod lab;
