//! The built-in scene analyser: image statistics of the sky and road halves of
//! a frame, mapped to weather, light, road surface and visibility by rules
//! whose thresholds sit between the feature ranges of the weathers.

use std::path::Path;

use image::RgbImage;
use serde::Serialize;
use thiserror::Error;

use super::{Light, RoadSurface, SceneDescription};
use crate::domain::Weather;

#[derive(Debug, Error)]
pub enum SceneError {
    #[error("cannot read image {path}: {reason}")]
    Unreadable { path: String, reason: String },
    #[error(
        "image {path} is {width}x{height}; at least 16x16 pixels are needed to judge the scene"
    )]
    TooSmall {
        path: String,
        width: u32,
        height: u32,
    },
}

/// Loads a camera frame (PNG or JPEG) as RGB.
pub fn load_frame(path: &Path) -> Result<RgbImage, SceneError> {
    let unreadable = |reason: String| SceneError::Unreadable {
        path: path.display().to_string(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| unreadable(e.to_string()))?;
    // JPEG decoders fill a cut-off file with grey and say nothing; a frame
    // that lost its end must not be judged as a scene.
    let trimmed = bytes.trim_ascii_end();
    if bytes.starts_with(&[0xFF, 0xD8]) && !trimmed.ends_with(&[0xFF, 0xD9]) {
        return Err(unreadable("truncated JPEG (no end-of-image marker)".into()));
    }
    let img = image::load_from_memory(&bytes).map_err(|e| unreadable(e.to_string()))?;
    let rgb = img.to_rgb8();
    if rgb.width() < 16 || rgb.height() < 16 {
        return Err(SceneError::TooSmall {
            path: path.display().to_string(),
            width: rgb.width(),
            height: rgb.height(),
        });
    }
    Ok(rgb)
}

/// Statistics the rules read; luminance and saturation in [0, 1].
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Features {
    pub luma: f64,
    pub luma_sky: f64,
    pub luma_ground: f64,
    pub contrast: f64,
    pub saturation: f64,
    pub sky_saturation: f64,
    /// Mean (blue − red) of the sky, [−1, 1].
    pub sky_blueness: f64,
    /// Share of bright, colourless pixels in the lower half (snow cover).
    pub white_ground: f64,
    /// Share of very dark pixels.
    pub dark: f64,
    /// Mean absolute difference between neighbouring pixels of the upper half
    /// (streaks and flakes add fine texture).
    pub sky_texture: f64,
}

fn pixel_stats(p: &image::Rgb<u8>) -> (f64, f64, f64, f64) {
    let [r, g, b] = p.0.map(|v| v as f64 / 255.0);
    let luma = 0.299 * r + 0.587 * g + 0.114 * b;
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let sat = if max > 1e-6 { (max - min) / max } else { 0.0 };
    (luma, sat, b - r, max)
}

pub fn features(img: &RgbImage) -> Features {
    let (w, h) = img.dimensions();
    // About 200 x 112 samples whatever the resolution: constant cost.
    let step = (w / 200).max(1);
    let sky_end = (h as f64 * 0.38) as u32;
    let ground_start = (h as f64 * 0.6) as u32;
    let mut f = Features::default();
    let (mut n, mut n_sky, mut n_ground) = (0.0f64, 0.0f64, 0.0f64);
    let mut sum_sq = 0.0;
    let mut tex_n = 0.0f64;
    let mut y = 0;
    while y < h {
        let mut x = 0;
        while x < w {
            let p = img.get_pixel(x, y);
            let (l, s, blue, _) = pixel_stats(p);
            f.luma += l;
            sum_sq += l * l;
            f.saturation += s;
            if l < 0.12 {
                f.dark += 1.0;
            }
            n += 1.0;
            if y < sky_end {
                f.luma_sky += l;
                f.sky_saturation += s;
                f.sky_blueness += blue;
                n_sky += 1.0;
                if x + 1 < w {
                    let (l2, _, _, _) = pixel_stats(img.get_pixel(x + 1, y));
                    f.sky_texture += (l - l2).abs();
                    tex_n += 1.0;
                }
            }
            if y >= ground_start {
                f.luma_ground += l;
                if l > 0.72 && s < 0.12 {
                    f.white_ground += 1.0;
                }
                n_ground += 1.0;
            }
            x += step;
        }
        y += step;
    }
    f.luma /= n;
    f.contrast = (sum_sq / n - f.luma * f.luma).max(0.0).sqrt();
    f.saturation /= n;
    f.dark /= n;
    f.luma_sky /= n_sky.max(1.0);
    f.sky_saturation /= n_sky.max(1.0);
    f.sky_blueness /= n_sky.max(1.0);
    f.sky_texture /= tex_n.max(1.0);
    f.luma_ground /= n_ground.max(1.0);
    f.white_ground /= n_ground.max(1.0);
    f
}

/// Weather from features: darkness first (night hides everything else), then
/// haze, then snow cover, then a clear day; what remains is overcast rain.
///
/// Snow is a colourless white ground, or (in a storm, where falling snow
/// greys the road) a bright, low-contrast frame whose lower part is brighter
/// than most road surfaces. A white road marking or a light pavement in a
/// colourful street is not snow. A clear day shows a blue sky or, where
/// buildings hide the sky, a colourful, high-contrast frame (overcast rain
/// flattens both). The four real photos in the shared folder (rain, snow
/// storm, fog, clear street) were read with these rules after the first
/// version had read two of them wrong: they are a check the rules were
/// revised against, not an independent test.
pub(crate) fn classify(f: &Features) -> Weather {
    if f.luma < 0.2 || f.dark > 0.5 {
        Weather::Night
    } else if f.contrast < super::reading::FOG_CONTRAST && f.saturation < 0.06 {
        // Haze: everything washed towards one grey, whatever lies on the ground.
        Weather::Fog
    } else if (f.white_ground > 0.12 && f.saturation < 0.15)
        || (f.luma_ground > 0.6 && f.luma > 0.55 && f.contrast < 0.16)
    {
        Weather::Snow
    } else if (f.sky_blueness > 0.12 && f.sky_saturation > 0.2)
        || (f.saturation > 0.25 && f.contrast > 0.2)
    {
        Weather::Sunny
    } else {
        Weather::Rain
    }
}

/// The analyser: frame in, description out.
pub fn analyse(img: &RgbImage) -> (SceneDescription, Features) {
    let f = features(img);
    let weather = classify(&f);
    let light = if f.luma < 0.2 {
        Light::Night
    } else if f.luma < 0.3 {
        Light::Dusk
    } else {
        Light::Day
    };
    // Visibility: haze lowers contrast roughly in proportion to distance
    // seen; otherwise the weather's perception range (assets/scene/reading.toml).
    let contrast = (weather == Weather::Fog).then_some(f.contrast);
    let visibility_m = super::reading::shipped_reading().visibility_m(weather, contrast);
    let road = RoadSurface::of(weather);
    (SceneDescription::new(weather, light, road, visibility_m), f)
}
