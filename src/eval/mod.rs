//! Evaluation: the paper's metrics, and (later) the scenarios and tables.

pub mod metrics;
