//! The per-trip metrics of the paper's Table 1, from the simulator's ground truth.

use std::time::Duration;

use serde::Serialize;

use crate::sim::{TripEnd, TripLog};

/// Population variance.
pub fn variance(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n
}

pub(crate) fn mean_abs(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        return 0.0;
    }
    xs.iter().map(|x| x.abs()).sum::<f64>() / xs.len() as f64
}

/// Backward differences divided by the sample period.
pub(crate) fn jerk(accel: &[f64], dt: f64) -> Vec<f64> {
    accel.windows(2).map(|w| (w[1] - w[0]) / dt).collect()
}

/// The peak jerk as the safety tests read it: the largest change between
/// the means of two consecutive `window`-sample spans, over every span
/// pair in `accel`, divided by the span's duration (at 50 Hz and a window
/// of 5, 0.1 s means, so one noisy sample is not read as a jerk). 0 when
/// `accel` holds fewer than two windows.
pub fn peak_jerk_of_means(accel: &[f64], dt: f64, window: usize) -> f64 {
    let w = window.max(1);
    let mean = |xs: &[f64]| xs.iter().sum::<f64>() / w as f64;
    (2 * w..=accel.len())
        .map(|n| {
            ((mean(&accel[n - w..n]) - mean(&accel[n - 2 * w..n - w])) / (w as f64 * dt)).abs()
        })
        .fold(0.0, f64::max)
}

/// Minimum time-to-collision over samples where the gap is closing; `None`
/// when the gap never closes (no conflict at all).
pub fn min_ttc(gaps: &[Option<f64>], closing: &[Option<f64>]) -> Option<f64> {
    gaps.iter()
        .zip(closing)
        .filter_map(|(g, c)| match (g, c) {
            (Some(g), Some(c)) if *c > 1e-3 => Some(g.max(0.0) / c),
            _ => None,
        })
        .reduce(f64::min)
}

/// The ten metrics the driving score weighs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    MinTtc,
    SvX,
    SvY,
    MeanAbsAx,
    MeanAbsJx,
    MeanAbsAy,
    MeanAbsJy,
    TripTime,
    MaxLateralError,
    Latency,
}

impl Metric {
    pub const ALL: [Metric; 10] = [
        Metric::MinTtc,
        Metric::SvX,
        Metric::SvY,
        Metric::MeanAbsAx,
        Metric::MeanAbsJx,
        Metric::MeanAbsAy,
        Metric::MeanAbsJy,
        Metric::TripTime,
        Metric::MaxLateralError,
        Metric::Latency,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Metric::MinTtc => "min_ttc",
            Metric::SvX => "sv_x",
            Metric::SvY => "sv_y",
            Metric::MeanAbsAx => "mean_abs_ax",
            Metric::MeanAbsJx => "mean_abs_jx",
            Metric::MeanAbsAy => "mean_abs_ay",
            Metric::MeanAbsJy => "mean_abs_jy",
            Metric::TripTime => "trip_time",
            Metric::MaxLateralError => "max_lateral_error",
            Metric::Latency => "latency",
        }
    }

    /// Column header in the printed table, with unit.
    pub fn header(self) -> &'static str {
        match self {
            Metric::MinTtc => "TTC s",
            Metric::SvX => "SVx",
            Metric::SvY => "SVy",
            Metric::MeanAbsAx => "|ax|",
            Metric::MeanAbsJx => "|Jx|",
            Metric::MeanAbsAy => "|ay|",
            Metric::MeanAbsJy => "|Jy|",
            Metric::TripTime => "time s",
            Metric::MaxLateralError => "lat.err m",
            Metric::Latency => "lat. ms",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TripMetrics {
    pub min_ttc: Option<f64>,
    pub sv_x: f64,
    pub sv_y: f64,
    pub mean_abs_ax: f64,
    pub mean_abs_jx: f64,
    pub mean_abs_ay: f64,
    pub mean_abs_jy: f64,
    pub trip_time: f64,
    pub max_lateral_error: f64,
    /// Time the policy took to produce the matrix, ms (none for a fixed matrix).
    pub latency_ms: Option<f64>,
    pub end: TripEnd,
}

impl TripMetrics {
    pub fn get(&self, m: Metric) -> Option<f64> {
        Some(match m {
            Metric::MinTtc => return self.min_ttc,
            Metric::SvX => self.sv_x,
            Metric::SvY => self.sv_y,
            Metric::MeanAbsAx => self.mean_abs_ax,
            Metric::MeanAbsJx => self.mean_abs_jx,
            Metric::MeanAbsAy => self.mean_abs_ay,
            Metric::MeanAbsJy => self.mean_abs_jy,
            Metric::TripTime => self.trip_time,
            Metric::MaxLateralError => self.max_lateral_error,
            Metric::Latency => return self.latency_ms,
        })
    }
}

pub fn trip_metrics(log: &TripLog, latency: Option<Duration>) -> TripMetrics {
    let col = |f: fn(&crate::sim::Sample) -> f64| log.samples.iter().map(f).collect::<Vec<f64>>();
    // Speed variances in the road frame (along and across the lane); accelerations
    // and jerks in the body frame, as the passenger feels them.
    let (vx, vy, ax, ay) = (
        col(|s| s.vx),
        col(|s| s.v_lateral),
        col(|s| s.ax),
        col(|s| s.ay),
    );
    let gaps: Vec<Option<f64>> = log.samples.iter().map(|s| s.lead_gap).collect();
    let closing: Vec<Option<f64>> = log.samples.iter().map(|s| s.closing_speed).collect();
    TripMetrics {
        min_ttc: min_ttc(&gaps, &closing),
        sv_x: variance(&vx),
        sv_y: variance(&vy),
        mean_abs_ax: mean_abs(&ax),
        mean_abs_jx: mean_abs(&jerk(&ax, log.period_s)),
        mean_abs_ay: mean_abs(&ay),
        mean_abs_jy: mean_abs(&jerk(&ay, log.period_s)),
        trip_time: log.samples.last().map_or(0.0, |s| s.t),
        max_lateral_error: log.samples.iter().map(|s| s.e_y.abs()).fold(0.0, f64::max),
        latency_ms: latency.map(|d| d.as_secs_f64() * 1e3),
        end: log.end,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn the_peak_jerk_of_means_reads_a_ramp_and_ignores_one_spike() {
        let dt = 0.02;
        // 2 m/s^3 for 1 s, then level: the means' slope is the ramp's.
        let ramp: Vec<f64> = (0..100).map(|k| 2.0 * (k.min(50) as f64) * dt).collect();
        assert!((peak_jerk_of_means(&ramp, dt, 5) - 2.0).abs() < 1e-9);
        // One 0.5 m/s^2 sample on a level road: 0.5 / 5 over 0.1 s, not 25.
        let mut spike = vec![1.0; 40];
        spike[20] = 1.5;
        assert!((peak_jerk_of_means(&spike, dt, 5) - 1.0).abs() < 1e-9);
        assert_eq!(peak_jerk_of_means(&spike[..9], dt, 5), 0.0);
    }

    #[test]
    fn variance_of_a_sine_is_half_its_amplitude_squared() {
        // Whole periods of A sin(ωt): variance A²/2, mean |x| 2A/π.
        let a = 3.0;
        let n = 100_000;
        let xs: Vec<f64> = (0..n)
            .map(|i| a * (2.0 * PI * 5.0 * i as f64 / n as f64).sin())
            .collect();
        assert!((variance(&xs) - a * a / 2.0).abs() < 1e-6);
        assert!((mean_abs(&xs) - 2.0 * a / PI).abs() < 1e-4);
    }

    #[test]
    fn jerk_of_a_ramp_is_its_slope() {
        let dt = 0.02;
        let accel: Vec<f64> = (0..100).map(|i| 1.5 * i as f64 * dt).collect();
        let j = jerk(&accel, dt);
        assert_eq!(j.len(), 99);
        assert!(j.iter().all(|x| (x - 1.5).abs() < 1e-9));
        // Constant acceleration: zero jerk; linear speed: variance of a uniform ramp = L²/12.
        let v: Vec<f64> = (0..=10000).map(|i| 20.0 * i as f64 / 10000.0).collect();
        assert!((variance(&v) - 400.0 / 12.0).abs() < 0.01);
    }

    #[test]
    fn ttc_is_gap_over_closing_speed_at_its_minimum() {
        // Gap closing at 2 m/s from 30 m while the closing speed falls linearly:
        // TTC(t) = (30 − 2t)/2 until the lead speeds up.
        let gaps = [Some(30.0), Some(20.0), Some(12.0), Some(11.0), None];
        let closing = [Some(2.0), Some(4.0), Some(4.0), Some(-1.0), None];
        assert_eq!(min_ttc(&gaps, &closing), Some(3.0));
        assert_eq!(min_ttc(&[Some(5.0)], &[Some(-1.0)]), None);
        assert_eq!(min_ttc(&[], &[]), None);
    }
}
