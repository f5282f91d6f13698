//! Synthetic dash-camera frames: a road in perspective with lane markings, a
//! lead car, roadside and sky, under one of the five weathers (rain streaks,
//! fog haze, snow cover and flakes, night darkness with headlights). Frames
//! are LABELLED SYNTHETIC; `drivetune scene render` regenerates the shipped set.
//!
//! Two drawing styles exist so that the analyser is tested on frames it was
//! not tuned on: `Style::Shipped` (fields and trees) and `Style::HeldOut`
//! (another horizon, palette, road width, buildings instead of fields).

use image::{Rgb, RgbImage};

use crate::domain::{ScenarioKind, Weather};
use crate::sim::Rng;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DrawStyle {
    Shipped,
    HeldOut,
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    let t = t.clamp(0.0, 1.0);
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn jitter(rng: &mut Rng, c: [f64; 3], amount: f64) -> [f64; 3] {
    let j = (rng.uniform() - 0.5) * 2.0 * amount;
    [c[0] + j, c[1] + j, c[2] + j]
}

/// Renders one frame.
pub fn render(
    scenario: ScenarioKind,
    weather: Weather,
    style: DrawStyle,
    seed: u64,
    width: u32,
    height: u32,
) -> RgbImage {
    let mut rng = Rng::new(seed ^ (weather as u64) << 8 ^ scenario.name().len() as u64);
    let (w, h) = (width as f64, height as f64);
    let held = style == DrawStyle::HeldOut;
    let horizon = h * if held {
        0.5 + 0.04 * rng.uniform()
    } else {
        0.4 + 0.04 * rng.uniform()
    };
    let vanish_x = w * (0.5 + 0.04 * (rng.uniform() - 0.5));
    let road_half_bottom = w * if held { 0.62 } else { 0.48 };
    let lanes: f64 = if scenario == ScenarioKind::LaneChange {
        2.0
    } else {
        1.0
    };
    let curve = if scenario == ScenarioKind::LeftTurn {
        -0.45 * w
    } else {
        0.0
    };

    // Palettes per weather: (sky top, sky bottom, roadside, asphalt, marking).
    let (mut sky_top, mut sky_bot, mut side, mut asphalt) = match weather {
        Weather::Sunny => (
            [60.0, 120.0, 215.0],
            [160.0, 200.0, 240.0],
            [70.0, 135.0, 55.0],
            [95.0, 95.0, 100.0],
        ),
        Weather::Rain => (
            [95.0, 100.0, 110.0],
            [140.0, 145.0, 150.0],
            [55.0, 95.0, 50.0],
            [62.0, 64.0, 70.0],
        ),
        Weather::Fog => (
            [185.0, 188.0, 192.0],
            [200.0, 202.0, 204.0],
            [120.0, 140.0, 115.0],
            [120.0, 120.0, 124.0],
        ),
        Weather::Snow => (
            [185.0, 190.0, 200.0],
            [215.0, 218.0, 225.0],
            [232.0, 236.0, 242.0],
            [170.0, 172.0, 178.0],
        ),
        Weather::Night => (
            [8.0, 10.0, 22.0],
            [22.0, 26.0, 45.0],
            [18.0, 30.0, 18.0],
            [35.0, 35.0, 40.0],
        ),
    };
    if held {
        // Another camera and place: warmer sky, browner roadside, lighter asphalt.
        let shift = |c: [f64; 3], d: [f64; 3]| [c[0] + d[0], c[1] + d[1], c[2] + d[2]];
        sky_top = shift(sky_top, [12.0, 6.0, -10.0]);
        sky_bot = shift(sky_bot, [10.0, 4.0, -8.0]);
        if weather != Weather::Snow {
            side = shift(side, [25.0, -5.0, 5.0]);
        }
        asphalt = shift(asphalt, [8.0, 8.0, 6.0]);
    }
    let marking = [235.0, 235.0, 230.0];
    let car_body = if held {
        [30.0, 60.0, 160.0]
    } else {
        [170.0, 30.0, 35.0]
    };
    let has_lead = scenario != ScenarioKind::LeftTurn;
    let car_depth = 0.22 + 0.05 * rng.uniform();

    let mut img = RgbImage::new(width, height);
    // Building silhouettes for the held-out style.
    let buildings: Vec<(f64, f64, f64)> = (0..8)
        .map(|_| {
            (
                rng.uniform() * w,
                0.05 * w + rng.uniform() * 0.1 * w,
                horizon - (0.1 + rng.uniform() * 0.25) * h,
            )
        })
        .collect();
    for py in 0..height {
        let y = py as f64 + 0.5;
        for px in 0..width {
            let x = px as f64 + 0.5;
            let mut c;
            // Depth of the ground point seen at this pixel: 0 at the horizon, 1 at the bottom.
            let d = ((y - horizon) / (h - horizon)).clamp(0.0, 1.0);
            if y < horizon {
                c = mix(sky_top, sky_bot, y / horizon);
                if held {
                    for &(bx, bw, top) in &buildings {
                        if (x - bx).abs() < bw / 2.0 && y > top && weather != Weather::Fog {
                            c = mix(
                                c,
                                [90.0, 88.0, 92.0],
                                if weather == Weather::Night { 0.3 } else { 0.8 },
                            );
                        }
                    }
                }
            } else {
                let centre = vanish_x + curve * (1.0 - d) * (1.0 - d) * (1.0 - d).sqrt();
                let half = road_half_bottom * d * if lanes > 1.0 { 1.5 } else { 1.0 };
                let off = x - centre;
                if off.abs() < half {
                    c = asphalt;
                    let u = (off + half) / (2.0 * half); // 0..1 across the road
                    // Lane markings: edges solid, centre dashed.
                    let line_w = 0.015 + 0.01 * d;
                    let edge = u < line_w || u > 1.0 - line_w;
                    let dash = lanes > 1.0
                        && (u - 0.5).abs() < line_w * 0.7
                        && ((1.0 / (d + 0.05)) * 3.0).fract() < 0.5;
                    if edge || dash {
                        c = if weather == Weather::Snow {
                            mix(c, marking, 0.3)
                        } else {
                            marking
                        };
                    }
                    if weather == Weather::Snow {
                        // Tyre tracks: darker bands where wheels ran.
                        let track = ((u * 4.0).fract() - 0.5).abs() < 0.08;
                        if track {
                            c = mix(c, [110.0, 110.0, 115.0], 0.6);
                        }
                    }
                    if weather == Weather::Rain && rng.uniform() < 0.02 {
                        c = mix(c, sky_bot, 0.5); // reflections on the wet surface
                    }
                } else {
                    c = side;
                    if !held
                        && weather != Weather::Snow
                        && ((x * 0.05).sin() * (y * 0.07).cos()) > 0.7
                    {
                        c = mix(c, [35.0, 70.0, 30.0], 0.5); // bushes
                    }
                }
                if has_lead {
                    let lane_shift = if lanes > 1.0 { -0.5 * half } else { 0.0 };
                    let car_y = horizon + car_depth * (h - horizon);
                    let car_centre = vanish_x
                        + curve * (1.0 - car_depth).powi(2)
                        + lane_shift * car_depth / d.max(1e-3) * d;
                    let car_w =
                        road_half_bottom * car_depth * 0.9 * if lanes > 1.0 { 0.8 } else { 1.0 };
                    let car_h = car_w * 0.7;
                    if (x - car_centre).abs() < car_w / 2.0 && y < car_y && y > car_y - car_h {
                        c = car_body;
                        let rear_light = (y - (car_y - car_h * 0.45)).abs() < car_h * 0.08
                            && ((x - car_centre).abs() > car_w * 0.32);
                        if rear_light {
                            c = [255.0, 40.0, 30.0];
                        }
                    }
                }
            }
            // Weather on top.
            match weather {
                Weather::Fog => {
                    let haze = if y < horizon {
                        0.92
                    } else {
                        0.9 * (1.0 - d).powf(0.6) + 0.25
                    };
                    c = mix(c, [205.0, 206.0, 208.0], haze);
                }
                Weather::Night => {
                    let lit = if y > horizon {
                        let centre = vanish_x + curve * (1.0 - d).powi(2);
                        let beam = (1.0
                            - ((x - centre) / (road_half_bottom * d * 1.2 + 1.0)).abs())
                        .max(0.0);
                        beam * (d * 2.0).min(1.0) * 0.6
                    } else {
                        0.0
                    };
                    c = [
                        c[0] * (0.35 + lit),
                        c[1] * (0.35 + lit),
                        c[2] * (0.3 + lit * 0.9),
                    ];
                }
                _ => {}
            }
            let c = jitter(&mut rng, c, 3.0);
            img.put_pixel(px, py, Rgb(c.map(|v| v.clamp(0.0, 255.0) as u8)));
        }
    }
    match weather {
        Weather::Rain => {
            // Slanted streaks.
            let n = (w * h / 900.0) as usize;
            let slant = if held { -0.35 } else { 0.25 };
            for _ in 0..n {
                let (x0, y0) = (rng.uniform() * w, rng.uniform() * h);
                let len = 8.0 + rng.uniform() * 14.0;
                for k in 0..len as usize {
                    let (x, y) = (x0 + slant * k as f64, y0 + k as f64);
                    if x >= 0.0 && y >= 0.0 && x < w && y < h {
                        let p = img.get_pixel_mut(x as u32, y as u32);
                        *p =
                            Rgb(mix(p.0.map(f64::from), [200.0, 205.0, 215.0], 0.45)
                                .map(|v| v as u8));
                    }
                }
            }
        }
        Weather::Snow => {
            let n = (w * h / 300.0) as usize;
            let r = if held { 2.0 } else { 1.2 };
            for _ in 0..n {
                let (cx, cy) = (rng.uniform() * w, rng.uniform() * h);
                for dy in -2i32..=2 {
                    for dx in -2i32..=2 {
                        let (x, y) = (cx + dx as f64, cy + dy as f64);
                        if (dx * dx + dy * dy) as f64 <= r * r
                            && x >= 0.0
                            && y >= 0.0
                            && x < w
                            && y < h
                        {
                            img.put_pixel(x as u32, y as u32, Rgb([248, 250, 252]));
                        }
                    }
                }
            }
        }
        _ => {}
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_deterministically_at_any_size() {
        let a = render(
            ScenarioKind::LeftTurn,
            Weather::Rain,
            DrawStyle::Shipped,
            3,
            160,
            90,
        );
        let b = render(
            ScenarioKind::LeftTurn,
            Weather::Rain,
            DrawStyle::Shipped,
            3,
            160,
            90,
        );
        assert_eq!(a, b);
        assert_eq!(a.dimensions(), (160, 90));
        let c = render(
            ScenarioKind::LeftTurn,
            Weather::Rain,
            DrawStyle::Shipped,
            4,
            160,
            90,
        );
        assert_ne!(a, c);
    }
}
