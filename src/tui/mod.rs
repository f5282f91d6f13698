//! The in-cabin terminal co-pilot: passenger view, safety-driver monitor,
//! memory view and the post-trip rating, on ratatui + crossterm.

mod app;
mod keys;
mod state;
mod view;

pub use app::{AppConfig, matrix_shown, run};

pub use app::TuiError;
pub use state::Charts;
pub use state::MatrixShown;
pub use state::ParamShown;
pub use state::Series;
pub use state::{AppState, RatingDialog, TripPhase, View};
pub use view::draw;
