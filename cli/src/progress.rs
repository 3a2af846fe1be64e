//! The precompute's progress bar: hidden until the work has run for a
//! second (a view read from the cache never shows one), then pixels done,
//! Mrays/s and the ETA on stderr.

use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

pub struct PrecomputeBar {
    bar: ProgressBar,
    start: Instant,
    shown: bool,
    quiet: bool,
}

impl PrecomputeBar {
    /// A bar that never draws when `quiet`.
    pub fn new(quiet: bool) -> PrecomputeBar {
        let bar = ProgressBar::with_draw_target(None, ProgressDrawTarget::hidden());
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} precompute [{bar:30}] {pos}/{len} pixels  {msg}  ETA {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        PrecomputeBar {
            bar,
            start: Instant::now(),
            shown: false,
            quiet,
        }
    }

    /// The callback of `nbf::precompute::precompute_cached`.
    pub fn update(&mut self, done: usize, all: usize, rays: u64) {
        self.bar.set_length(all as u64);
        self.bar.set_position(done.min(all) as u64);
        let s = self.start.elapsed().as_secs_f64();
        self.bar
            .set_message(format!("{:.2} Mrays/s", rays as f64 / s.max(1e-9) * 1e-6));
        if !self.shown && !self.quiet && self.start.elapsed() > Duration::from_secs(1) {
            self.bar.set_draw_target(ProgressDrawTarget::stderr());
            self.shown = true;
        }
    }
}

impl Drop for PrecomputeBar {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}
