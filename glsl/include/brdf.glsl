// The subset of Burley's principled BRDF (SIGGRAPH 2012 course notes) nbf
// shades: base colour, roughness, metallic, specular. Diffuse with Burley's
// retro-reflection term, GGX specular with alpha = roughness^2, Schlick
// Fresnel from F0 = mix(0.08 specular, base, metallic), and the separable
// Smith GGX shadowing with Burley's alpha_g = (0.5 + roughness / 2)^2.
// The same arithmetic as scene::brdf in Rust.
const float NBF_PI = 3.14159265358979;

float schlick_weight(float c) {
    const float m = clamp(1.0 - c, 0.0, 1.0);
    const float m2 = m * m;
    return m2 * m2 * m;
}

float smith_g1_ggx(float ndv, float a) {
    const float a2 = a * a, c2 = ndv * ndv;
    return 2.0 * ndv / (ndv + sqrt(a2 + (1.0 - a2) * c2));
}

// f_r(l, v) for unit normal n, light direction l and view direction v
// (both pointing away from the surface); 0 below either horizon.
vec3 principled_brdf(vec3 n, vec3 l, vec3 v, vec3 base, float roughness, float metallic, float specular) {
    const float ndl = dot(n, l), ndv = dot(n, v);
    if (ndl <= 0.0 || ndv <= 0.0) return vec3(0.0);
    const vec3 h = normalize(l + v);
    const float ndh = max(dot(n, h), 0.0), ldh = max(dot(l, h), 0.0);
    const float fl = schlick_weight(ndl), fv = schlick_weight(ndv);
    const float fd90 = 0.5 + 2.0 * ldh * ldh * roughness;
    const float fd = mix(1.0, fd90, fl) * mix(1.0, fd90, fv);
    const float a = max(roughness * roughness, 1e-3);
    const float a2 = a * a;
    const float t = ndh * ndh * (a2 - 1.0) + 1.0;
    const float d = a2 / (NBF_PI * t * t);
    const vec3 f0 = mix(vec3(0.08 * specular), base, metallic);
    const vec3 f = mix(f0, vec3(1.0), schlick_weight(ldh));
    const float ag = (0.5 + 0.5 * roughness) * (0.5 + 0.5 * roughness);
    const float g = smith_g1_ggx(ndl, ag) * smith_g1_ggx(ndv, ag);
    return (1.0 - metallic) * base / NBF_PI * fd + d * f * g / (4.0 * ndl * ndv);
}
