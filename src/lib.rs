//! roadsense: real-time estimation of the road profile under each wheel and the four tyre
//! normal forces from body-mounted sensors (after Im, Oh & Kim, IEEE Access 10, 2022).
//!
//! The library holds all the work; the `roadsense` binary parses arguments and calls it.

pub mod bench;
pub mod dataset;
pub mod error;
pub mod estimators;
pub mod eval;
pub mod io;
pub mod model;
pub mod report;
pub mod ridge;
pub mod road;
pub mod seeds;
pub mod sensors;
pub mod signal;
pub mod sim;
pub mod train;
pub mod units;
pub mod vehicle;
pub mod wheel;

pub use error::{Error, Result};

/// roadsense's version, as written into every sidecar.
pub const VERSION: &str = env!("CARGO_PKG_VERSION");

/// Git revision the library was built from (`unknown` outside a git checkout).
pub const GIT_REVISION: &str = env!("ROADSENSE_GIT_REVISION");
