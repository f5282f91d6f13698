//! The small types every box of the paper shares: the action matrix P and
//! its six parameters, the driving styles, the scenarios and the weathers. Imported by all,
//! importing nothing of the project.

mod matrix;
mod percentile;
mod scenario;
mod style;
mod weather;

pub use matrix::{ActionMatrix, Param, ParseMatrixError};
pub use percentile::percentile;
pub use scenario::{ScenarioKind, UnknownScenario};
pub use style::Style;
pub use weather::Weather;
