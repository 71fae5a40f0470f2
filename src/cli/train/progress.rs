//! The progress bar of a training run: steps, loss terms, images/s and ETA, with a line per
//! validation.

use anchordist::train::trainer::Event;
use anyhow::Context;

/// Draws a run's [`Event`]s.
pub struct TrainBar {
    bar: indicatif::ProgressBar,
    /// Images per second, smoothed over steps.
    rate: f64,
}

impl TrainBar {
    /// A bar of no steps yet (the run's start sets them).
    pub fn new() -> anyhow::Result<Self> {
        let bar = indicatif::ProgressBar::new(0).with_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} steps {msg} eta {eta}")
                .context("progress bar template")?,
        );
        Ok(TrainBar { bar, rate: 0.0 })
    }

    /// Shows `event`.
    pub fn show(&mut self, event: Event) {
        match event {
            Event::Start { step, total } => {
                self.bar.set_length(total);
                self.bar.set_position(step);
            }
            Event::Step(s) => {
                let r = s.images as f64 / s.seconds.max(1e-9);
                self.rate = if self.rate == 0.0 {
                    r
                } else {
                    0.9 * self.rate + 0.1 * r
                };
                let t = &s.terms;
                let uncertainty = if t.uncertainty != 0.0 {
                    format!(" unc {:.3}", t.uncertainty)
                } else {
                    String::new()
                };
                self.bar.set_message(format!(
                    "loss {:.3} (box {:.3} dist {:.3} obj {:.3} noobj {:.3}{uncertainty}) {:.1} img/s",
                    t.total(),
                    t.bbox,
                    t.distance,
                    t.objectness,
                    t.no_objectness,
                    self.rate
                ));
                self.bar.set_position(s.step);
            }
            Event::Validation { step, loss, report } => {
                let a = &report.association;
                self.bar.println(format!(
                    "step {step}: val loss {loss:.3}; association delta1 {:.3} AbsRel {:.3} RMSE {:.2} m ({} objects)",
                    a.delta1, a.abs_rel, a.rmse, a.count
                ));
            }
            Event::Checkpoint(_) => {}
        }
    }

    /// Leaves the bar at its last step.
    pub fn finish(&self) {
        self.bar.finish();
    }
}
