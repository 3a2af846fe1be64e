// Per-pixel RGB results of the basis kernels, written as `Rows` of 3 columns
// (stride 8, padding zero) in the storage type: the layout the DPI/TPI
// networks write, so a renderer consumes every method's output alike.
// Needs, before inclusion: `writeonly buffer { uvec4 y[]; }` and a global
// `uint saturated` (values clamped by sfp_saturate, added to stats by main).
void store_rgb(uint row, afpvec4 v) {
    v = sfp_saturate(afpvec4(v.xyz, afp(0)), saturated);
#if SFP_PER_UVEC4 == 8
    y[row] = sfp_pack8(v, afpvec4(0));
#else
    y[2 * row] = sfp_pack4(v);
    y[2 * row + 1] = uvec4(0);
#endif
}
