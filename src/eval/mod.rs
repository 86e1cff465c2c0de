//! Evaluation: the paper's metrics, and (later) the scenarios and tables.

pub mod metrics;
pub mod report;
pub mod run;
