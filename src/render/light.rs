//! Opening a light: an equirectangular `.exr` / `.hdr` file or a built-in
//! (`builtin:sky`, `builtin:uniform:R,G,B`, `builtin:split:R,G,B:R,G,B`),
//! as an octahedral map at the networks' resolution. Every command that
//! takes a light reads it here; the light rule that scales it for the
//! networks is `nn::LightNorm`, applied where a method needs it.

use std::path::Path;

use crate::error::{Error, Result};
use crate::sphere::octahedral::SphericalMap;

/// A light opened from its name.
pub struct Light {
    /// The map.
    pub map: SphericalMap,
    /// Texel values below zero that the file held and were clamped to 0.
    pub negative_clamped: usize,
}

impl Light {
    /// The light `spec` names, at n × n.
    pub fn open(spec: &str, n: usize) -> Result<Light> {
        let builtin = |map| {
            Ok(Light {
                map,
                negative_clamped: 0,
            })
        };
        let bad = |why: String| Error::BadLight {
            spec: spec.to_string(),
            why,
        };
        if spec == "builtin:sky" {
            return builtin(crate::sphere::builtin_sky(n));
        }
        // Three finite non-negative radiances "R,G,B".
        let rgb = |text: &str, form: &str| -> Result<[f32; 3]> {
            let v: Vec<f32> = text
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<std::result::Result<_, _>>()
                .map_err(|_| bad(format!("expected {form} (R,G,B: three numbers)")))?;
            if v.len() != 3 || v.iter().any(|x| !x.is_finite() || *x < 0.0) {
                return Err(bad(format!(
                    "expected {form} with three finite non-negative radiances"
                )));
            }
            Ok([v[0], v[1], v[2]])
        };
        if let Some(text) = spec.strip_prefix("builtin:uniform:") {
            let c = rgb(text, "builtin:uniform:R,G,B")?;
            if c.iter().all(|&x| x == 0.0) {
                return Err(bad("the light is black (all three radiances zero)".into()));
            }
            return builtin(SphericalMap::from_fn(n, 1, |_| c));
        }
        if let Some(text) = spec.strip_prefix("builtin:split:") {
            // One colour above the horizon (z > 0), another below: a light
            // whose colour varies across the sphere, not only its level.
            let form = "builtin:split:R,G,B:R,G,B (above the horizon, then below)";
            let (up, down) = text
                .split_once(':')
                .ok_or_else(|| bad(format!("expected {form}")))?;
            let (up, down) = (rgb(up, form)?, rgb(down, form)?);
            if up.iter().chain(&down).all(|&x| x == 0.0) {
                return Err(bad("the light is black (every radiance zero)".into()));
            }
            return builtin(SphericalMap::from_fn(n, 4, |d| {
                if d[2] > 0.0 { up } else { down }
            }));
        }
        if spec.starts_with("builtin:") {
            return Err(bad(
                "unknown built-in light: use builtin:sky, builtin:uniform:R,G,B or \
                 builtin:split:R,G,B:R,G,B"
                    .into(),
            ));
        }
        let (eq, report) = crate::sphere::envmap::load_equirect(Path::new(spec))?;
        Ok(Light {
            map: eq.to_octahedral(n, 4),
            negative_clamped: report.negative_clamped,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_lights_open_and_bad_forms_say_why() {
        let l = Light::open("builtin:uniform:0,2,0", 8).unwrap();
        assert!(l.map.rgb.iter().all(|t| *t == [0.0, 2.0, 0.0]));
        let s = Light::open("builtin:split:1,0,0:0,0,1", 8).unwrap();
        assert!(s.map.rgb.contains(&[1.0, 0.0, 0.0]));
        assert!(s.map.rgb.contains(&[0.0, 0.0, 1.0]));
        for (spec, why) in [
            ("builtin:uniform:1,2", "three"),
            ("builtin:uniform:0,0,0", "black"),
            ("builtin:split:1,0,0", "builtin:split:R,G,B:R,G,B"),
            ("builtin:moon", "unknown built-in"),
        ] {
            let e = Light::open(spec, 8).err().expect(spec).to_string();
            assert!(e.contains(spec) && e.contains(why), "{spec}: {e}");
        }
        let e = Light::open("/nonexistent/sky.exr", 8)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("/nonexistent/sky.exr"), "{e}");
    }
}
