//! Rendering: the DPI shading pipeline (neural on the device, the ground
//! truth by quadrature), the side-by-side comparisons with the classical
//! bases, figures, and writing frames (EXR, PNG).

pub mod compare;
pub mod dpi;
pub mod figure;
pub mod output;
