//! Evaluation: the depth metrics of docs/method.md §7 and detection metrics.

pub mod ablation;
pub mod box_fit;
pub mod calibration;
pub mod evaluate;
pub mod geometric;
pub mod metrics;
pub mod protocol;
pub mod report;
pub mod run;
pub mod svr;

#[cfg(test)]
mod devkit_oracle;
