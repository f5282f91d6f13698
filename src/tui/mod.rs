//! The in-cabin terminal co-pilot: passenger view, safety-driver monitor,
//! memory view and the post-trip rating, on ratatui + crossterm.

mod app;
mod keys;
mod state;
mod view;

pub use app::{AppConfig, TuiError, matrix_shown, run};
pub use keys::spoken_stars;
pub use state::{AppState, Charts, MatrixShown, ParamShown, RatingDialog, Series, TripPhase, View};
pub use view::draw;
