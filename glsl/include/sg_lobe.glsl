// The spherical-Gaussian pieces shared by sg_dpi.comp and sg_tpi.comp. The
// includer declares the light lobes `l` ([3][JL][2] vec4: (ll mu_l, ll),
// (a_l, 0, 0, 0), fp32) and the spec constant JL.

// Signed octahedral decode (Meyer et al. 2010), the inverse of the launcher's encode.
vec3 oct_decode(vec2 e) {
    vec3 d = vec3(e, 1.0 - abs(e.x) - abs(e.y));
    if (d.z < 0.0) d.xy = (1.0 - abs(d.yx)) * mix(vec2(-1.0), vec2(1.0), greaterThanEqual(d.xy, vec2(0.0)));
    return normalize(d);
}

// sum_l a_l * 2 pi-less product integral of exp(w.x - s) with light lobe l of
// channel c: (e^{|u| - S} - e^{-|u| - S}) / |u|, u = w + ll mu_l, S = s + ll.
// A single lobe is w = lambda mu, s = lambda; a product of lobes is a lobe
// (the w and s add), so the same sum serves the double and the triple
// product. fp32 in every variant: |u| - S cancels (both near the summed
// sharpness, up to thousands), which fp16 cannot resolve.
float light_sum(uint c, vec3 w, float s) {
    float acc = 0.0;
    for (uint k = 0; k < JL; k++) {
        const vec4 wl = l[2 * (c * JL + k)];
        const float al = l[2 * (c * JL + k) + 1].x;
        const float u = length(w + wl.xyz);
        const float sum = s + wl.w;
        // (e^u - e^-u)/u -> 2 + u^2/3 as u -> 0, where the difference cancels.
        const float kk = u < 1e-3 ? exp(-sum) * (2.0 + u * u / 3.0)
                                  : (exp(u - sum) - exp(-u - sum)) / u;
        acc += al * kk;
    }
    return acc;
}
