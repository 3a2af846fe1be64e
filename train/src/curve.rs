//! Training curves: the `curve.csv` a stage appends to, read back.

use std::path::Path;

use super::run::LogPoint;
use nbf::error::{Error, Result};

/// Reads the `curve.csv` that `nbf train` appends to (step,loss,l_ed,l_dpi,val_dpi);
/// a resumed run repeats the steps after its checkpoint: the last row of a step wins.
pub fn read_csv(path: &Path) -> Result<Vec<LogPoint>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    Ok(text
        .lines()
        .skip(1)
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f.len() == 5).then(|| LogPoint {
                step: f[0].parse().unwrap_or(0),
                loss: f[1].parse().unwrap_or(f32::NAN),
                l_ed: f[2].parse().unwrap_or(f32::NAN),
                l_dpi: f[3].parse().unwrap_or(f32::NAN),
                val_dpi: f[4].parse().unwrap_or(f32::NAN),
                val_tpi: f32::NAN,
            })
        })
        .fold(Vec::<LogPoint>::new(), |mut v, p| {
            while v.last().is_some_and(|q| q.step >= p.step) {
                v.pop();
            }
            v.push(p);
            v
        }))
}
