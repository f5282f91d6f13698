//! The small types every box of the paper shares: the action matrix P and
//! its six parameters, the driving styles, the weathers. Imported by all,
//! importing nothing of the project.

mod matrix;
mod style;
mod weather;

pub use matrix::{ActionMatrix, Param, ParseMatrixError};
pub use style::Style;
pub use weather::Weather;
