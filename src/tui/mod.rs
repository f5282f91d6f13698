//! The in-cabin terminal co-pilot: passenger view, safety-driver monitor,
//! memory view and the post-trip rating, on ratatui + crossterm.

mod app;
mod keys;
mod state;
mod view;

pub use app::{AppConfig, TuiError, matrix_shown, run};
pub use keys::{Action, handle_key};
pub use state::{
    AppState, CHART_WINDOW_S, Charts, MatrixShown, ParamShown, RatingDialog, Series, TripPhase,
    View,
};
pub use view::{KEYS, MIN_HEIGHT, MIN_WIDTH, draw};
