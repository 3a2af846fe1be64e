//! Rendering: the DPI and TPI shading pipelines (neural on the device, the
//! ground truth by quadrature), the classical bases at any storage, the
//! comparisons of one light, the cache of traced views, baked folders, and
//! writing frames (EXR, PNG).

pub mod baked;
pub mod compare;
pub mod light;
pub mod light_path;
pub mod methods;
pub mod output;
pub mod shading;
pub mod surface;
pub mod view_cache;
