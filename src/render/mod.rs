//! Rendering outputs: figures of comparisons (and, later, the DPI shading and
//! TPI relighting pipelines).

pub mod figure;
