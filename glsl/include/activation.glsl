// The activation after an affine map, shared by the dense, fused-MLP and
// convolution kernels. The codes are what `Activation::code()` gives on the
// Rust side (nn::spec); the launchers pass them as specialization constants.
// Needs precision.glsl included before it.
#define ACT_NONE 1
#define ACT_RELU 2
#define ACT_LEAKY 3

// `slope`: LeakyReLU's negative slope (ignored by the other codes).
afpvec4 activate(afpvec4 v, uint act, float slope) {
    if (act == ACT_RELU) return max(v, afpvec4(0));
    if (act == ACT_LEAKY) return mix(v * afp(slope), v, greaterThanEqual(v, afpvec4(0)));
    return v;
}
