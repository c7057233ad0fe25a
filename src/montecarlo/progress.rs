//! A progress bar for a campaign (feature `progress`): the one place fusekit draws to a
//! terminal, kept out of the default build.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

use super::{CampaignObserver, RunIndex};

/// An indicatif progress bar: runs done, rate, ETA, and the number of failed runs.
///
/// [`ProgressObserver::new`] draws on stderr and hides itself when stderr is not a
/// terminal (redirected, or captured by a CI log).
#[derive(Debug, Clone)]
pub struct ProgressObserver {
    bar: ProgressBar,
    failed: std::sync::Arc<AtomicUsize>,
}

/// The bar's indicatif template.
const PROGRESS_TEMPLATE: &str =
    "{elapsed_precise} [{bar:40}] {pos}/{len} runs ({rate} runs/s, eta {eta}) {msg}";

impl ProgressObserver {
    /// A bar on stderr (hidden when stderr is not a terminal).
    pub fn new() -> Self {
        Self::with_bar(ProgressBar::new(0))
    }

    /// A bar that draws nowhere, for callers that want the bookkeeping only.
    pub fn hidden() -> Self {
        Self::with_bar(ProgressBar::hidden())
    }

    /// An observer driving `bar` (its length is set when the campaign starts, its style
    /// replaced by the harness's).
    pub fn with_bar(bar: ProgressBar) -> Self {
        let style = ProgressStyle::with_template(PROGRESS_TEMPLATE)
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .with_key(
                "rate",
                |state: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                    let _ = write!(w, "{:.0}", state.per_sec());
                },
            )
            .progress_chars("=> ");
        bar.set_style(style);
        Self {
            bar,
            failed: Default::default(),
        }
    }

    /// The underlying bar.
    pub fn bar(&self) -> &ProgressBar {
        &self.bar
    }
}

impl Default for ProgressObserver {
    fn default() -> Self {
        Self::new()
    }
}

impl CampaignObserver for ProgressObserver {
    fn on_start(&self, runs: usize, _threads: usize) {
        self.failed.store(0, Ordering::Relaxed);
        self.bar.set_length(runs as u64);
        self.bar.reset();
    }

    fn on_run_done(&self, _run: RunIndex, _elapsed: Duration, succeeded: bool) {
        if !succeeded {
            let failed = self.failed.fetch_add(1, Ordering::Relaxed) + 1;
            self.bar.set_message(format!("{failed} failed"));
        }
        self.bar.inc(1);
    }

    fn on_finish(&self, _wall_time: Duration, failed: usize) {
        // Workers set the message racing each other (one may write a stale count after a
        // later one): the final count comes from the campaign.
        if failed > 0 {
            self.bar.set_message(format!("{failed} failed"));
        }
        self.bar.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_template_is_valid() {
        assert!(ProgressStyle::with_template(PROGRESS_TEMPLATE).is_ok());
    }
}
