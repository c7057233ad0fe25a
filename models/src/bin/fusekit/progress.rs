//! Progress on long runs: a bar over the filter's time, a spinner for the simulation. Both
//! draw on stderr and only on a terminal.

use std::time::Duration;

use fusekit::run::RunObserver;
use fusekit_models::rd08::FlightObserver;
use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar over the filter's time.
pub struct Progress {
    bar: ProgressBar,
    t0: f64,
}

impl Progress {
    /// A bar with nothing started yet.
    pub fn new() -> Self {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} s of flight ({eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        Progress { bar, t0: 0.0 }
    }

    /// A spinner with `message`, ticking until dropped or finished.
    pub fn spinner(message: &str) -> ProgressBar {
        let bar = ProgressBar::new_spinner().with_message(message.to_string());
        bar.enable_steady_tick(Duration::from_millis(100));
        bar
    }
}

impl FlightObserver for Progress {
    fn started(&mut self, label: &str, t_start: f64, t_end: f64) {
        self.t0 = t_start;
        self.bar.reset();
        self.bar
            .set_length((t_end - t_start).max(0.0).ceil() as u64);
        self.bar.set_message(label.to_string());
    }
}

impl RunObserver for Progress {
    fn on_step(&mut self, _k: usize, t: f64) {
        self.bar.set_position((t - self.t0).max(0.0) as u64);
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.bar.finish_and_clear();
    }
}
