use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The paper's policy P = [[Kp Ki Kd], [W_l W_h W_s]]: PID gains of the
/// longitudinal speed loop and the weights of the lateral MPC.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActionMatrix {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub w_lat: f64,
    pub w_heading: f64,
    pub w_steer: f64,
}

/// One entry of the action matrix, for code that walks all six.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Param {
    Kp,
    Ki,
    Kd,
    WLat,
    WHeading,
    WSteer,
}

impl Param {
    pub const ALL: [Param; 6] = [
        Param::Kp,
        Param::Ki,
        Param::Kd,
        Param::WLat,
        Param::WHeading,
        Param::WSteer,
    ];

    /// The name used in files, JSON and on screen.
    pub fn name(self) -> &'static str {
        match self {
            Param::Kp => "kp",
            Param::Ki => "ki",
            Param::Kd => "kd",
            Param::WLat => "w_lat",
            Param::WHeading => "w_heading",
            Param::WSteer => "w_steer",
        }
    }

    pub(crate) fn from_name(name: &str) -> Option<Param> {
        Param::ALL.into_iter().find(|p| p.name() == name)
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl ActionMatrix {
    pub fn get(&self, param: Param) -> f64 {
        match param {
            Param::Kp => self.kp,
            Param::Ki => self.ki,
            Param::Kd => self.kd,
            Param::WLat => self.w_lat,
            Param::WHeading => self.w_heading,
            Param::WSteer => self.w_steer,
        }
    }

    pub fn set(&mut self, param: Param, value: f64) {
        match param {
            Param::Kp => self.kp = value,
            Param::Ki => self.ki = value,
            Param::Kd => self.kd = value,
            Param::WLat => self.w_lat = value,
            Param::WHeading => self.w_heading = value,
            Param::WSteer => self.w_steer = value,
        }
    }

    /// Builds a matrix from a function of the parameter.
    pub fn from_fn(mut value: impl FnMut(Param) -> f64) -> ActionMatrix {
        ActionMatrix {
            kp: value(Param::Kp),
            ki: value(Param::Ki),
            kd: value(Param::Kd),
            w_lat: value(Param::WLat),
            w_heading: value(Param::WHeading),
            w_steer: value(Param::WSteer),
        }
    }
}

impl fmt::Display for ActionMatrix {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "[[Kp {:.3} Ki {:.3} Kd {:.3}] [W_l {:.3} W_h {:.3} W_s {:.3}]]",
            self.kp, self.ki, self.kd, self.w_lat, self.w_heading, self.w_steer
        )
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum ParseMatrixError {
    #[error(
        "expected six comma-separated numbers kp,ki,kd,w_lat,w_heading,w_steer, got {0} value(s)"
    )]
    Count(usize),
    #[error("'{0}' is not a number")]
    Number(String),
}

/// Parses `kp,ki,kd,w_lat,w_heading,w_steer`, the form the CLI accepts. The
/// values are not range-checked here: that is the envelope's job.
impl FromStr for ActionMatrix {
    type Err = ParseMatrixError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let parts: Vec<&str> = s.split(',').map(str::trim).collect();
        if parts.len() != 6 {
            return Err(ParseMatrixError::Count(parts.len()));
        }
        let mut values = [0.0; 6];
        for (slot, part) in values.iter_mut().zip(&parts) {
            *slot = part
                .parse::<f64>()
                .map_err(|_| ParseMatrixError::Number(part.to_string()))?;
        }
        Ok(ActionMatrix::from_fn(|p| values[p as usize]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_six_numbers_in_paper_order() {
        let m: ActionMatrix = "1, 0.1, 0, 1.0, 0.1, 2".parse().unwrap();
        assert_eq!(m.kp, 1.0);
        assert_eq!(m.ki, 0.1);
        assert_eq!(m.kd, 0.0);
        assert_eq!(m.w_lat, 1.0);
        assert_eq!(m.w_heading, 0.1);
        assert_eq!(m.w_steer, 2.0);
    }

    #[test]
    fn rejects_wrong_count_and_words() {
        assert_eq!(
            "1,2".parse::<ActionMatrix>(),
            Err(ParseMatrixError::Count(2))
        );
        assert_eq!(
            "1,2,3,4,5,x".parse::<ActionMatrix>(),
            Err(ParseMatrixError::Number("x".into()))
        );
    }

    #[test]
    fn get_set_round_trip_every_param() {
        let mut m = ActionMatrix::from_fn(|_| 0.0);
        for (i, p) in Param::ALL.into_iter().enumerate() {
            m.set(p, i as f64 + 0.5);
        }
        for (i, p) in Param::ALL.into_iter().enumerate() {
            assert_eq!(m.get(p), i as f64 + 0.5);
            assert_eq!(Param::from_name(p.name()), Some(p));
        }
    }
}
