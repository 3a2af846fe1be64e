//! Rendering: the DPI and TPI shading pipelines (neural on the device, the
//! ground truth by quadrature), the classical bases at any storage, the
//! comparisons, the storage sweep, the rotating-light animation, figures,
//! and writing frames (EXR, PNG).

pub mod bench;
pub mod compare;
pub mod figure;
pub mod light;
pub mod methods;
pub mod output;
pub mod plot;
pub mod shading;
pub mod stress;
pub mod view_cache;
