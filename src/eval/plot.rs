//! Grouped bar charts as standalone SVG (the paper's figures are bar charts);
//! no plotting dependency for a handful of rectangles.

use std::fmt::Write as _;

/// One group of bars (e.g. a directness level) with one value per series.
pub(crate) struct BarGroup {
    pub label: String,
    pub values: Vec<f64>,
}

/// `series` names the bars within each group; values share one y axis from 0
/// to `y_max` (or the largest value).
pub(crate) fn bar_chart_svg(
    title: &str,
    y_label: &str,
    series: &[&str],
    groups: &[BarGroup],
    y_max: Option<f64>,
) -> String {
    const W: f64 = 640.0;
    const H: f64 = 400.0;
    const LEFT: f64 = 70.0;
    const RIGHT: f64 = 20.0;
    const TOP: f64 = 50.0;
    const BOTTOM: f64 = 60.0;
    // Colour-blind-safe (Okabe-Ito).
    const COLOURS: [&str; 4] = ["#999999", "#E69F00", "#0072B2", "#009E73"];
    let largest = groups
        .iter()
        .flat_map(|g| g.values.iter().copied())
        .fold(0.0_f64, f64::max);
    let y_max = y_max.unwrap_or(largest).max(1e-9) * 1.1;
    let plot_w = W - LEFT - RIGHT;
    let plot_h = H - TOP - BOTTOM;
    let y = |v: f64| TOP + plot_h * (1.0 - (v / y_max).clamp(0.0, 1.0));
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="{W}" height="{H}" fill="white"/>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="24" text-anchor="middle" font-size="15">{}</text>"#,
        W / 2.0,
        escape(title)
    );
    for i in 0..=5 {
        let v = y_max / 1.1 * i as f64 / 5.0;
        let yy = y(v);
        let _ = writeln!(
            svg,
            "<line x1=\"{LEFT}\" y1=\"{yy:.1}\" x2=\"{:.1}\" y2=\"{yy:.1}\" stroke=\"#dddddd\"/><text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
            W - RIGHT,
            LEFT - 6.0,
            yy + 4.0,
            trim(v)
        );
    }
    let _ = writeln!(
        svg,
        r#"<text x="16" y="{:.1}" transform="rotate(-90 16 {:.1})" text-anchor="middle">{}</text>"#,
        TOP + plot_h / 2.0,
        TOP + plot_h / 2.0,
        escape(y_label)
    );
    let group_w = plot_w / groups.len().max(1) as f64;
    let bar_w = group_w * 0.8 / series.len().max(1) as f64;
    for (gi, g) in groups.iter().enumerate() {
        let x0 = LEFT + gi as f64 * group_w + group_w * 0.1;
        for (si, v) in g.values.iter().enumerate() {
            let x = x0 + si as f64 * bar_w;
            let top = y(*v);
            let _ = writeln!(
                svg,
                r#"<rect x="{x:.1}" y="{top:.1}" width="{:.1}" height="{:.1}" fill="{}"><title>{}: {}</title></rect><text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="10">{}</text>"#,
                bar_w * 0.9,
                (TOP + plot_h - top).max(0.0),
                COLOURS[si % COLOURS.len()],
                escape(series.get(si).copied().unwrap_or("")),
                trim(*v),
                x + bar_w * 0.45,
                top - 3.0,
                trim(*v)
            );
        }
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
            x0 + group_w * 0.4,
            TOP + plot_h + 18.0,
            escape(&g.label)
        );
    }
    for (si, name) in series.iter().enumerate() {
        let x = LEFT + si as f64 * 150.0;
        let yy = H - 18.0;
        let _ = writeln!(
            svg,
            r#"<rect x="{x:.1}" y="{:.1}" width="12" height="12" fill="{}"/><text x="{:.1}" y="{yy:.1}">{}</text>"#,
            yy - 10.0,
            COLOURS[si % COLOURS.len()],
            x + 16.0,
            escape(name)
        );
    }
    svg.push_str("</svg>\n");
    svg
}

/// One line of a panel: its legend name and its (x, y) points.
pub(crate) struct Line {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// One small chart of a grid: a title, the y axis' label and its lines.
pub(crate) struct Panel {
    pub title: String,
    pub y_label: String,
    pub lines: Vec<Line>,
}

/// At most this many points per line: a trip sampled at 50 Hz has ~1 500,
/// more than a 200-pixel panel can show, and the file stays small.
const MAX_POINTS: usize = 300;

/// Line charts in a grid, `columns` panels per row, each with its own axes
/// scaled to its data; the lines share colours (and one legend) across panels.
pub(crate) fn panel_grid_svg(
    title: &str,
    x_label: &str,
    columns: usize,
    panels: &[Panel],
) -> String {
    const PW: f64 = 230.0;
    const PH: f64 = 150.0;
    const LEFT: f64 = 52.0;
    const TOP: f64 = 30.0;
    const GAP_X: f64 = 18.0;
    const GAP_Y: f64 = 46.0;
    const COLOURS: [&str; 4] = ["#999999", "#0072B2", "#E69F00", "#009E73"];
    let columns = columns.max(1);
    let rows = panels.len().div_ceil(columns).max(1);
    let width = LEFT + columns as f64 * (PW + GAP_X + LEFT);
    let height = 50.0 + rows as f64 * (PH + TOP + GAP_Y) + 30.0;
    let mut svg = String::new();
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0}" height="{height:.0}" viewBox="0 0 {width:.0} {height:.0}" font-family="sans-serif" font-size="11">"#
    );
    let _ = writeln!(
        svg,
        r#"<rect width="{width:.0}" height="{height:.0}" fill="white"/>"#
    );
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        width / 2.0,
        escape(title)
    );
    for (i, panel) in panels.iter().enumerate() {
        let x0 = LEFT + (i % columns) as f64 * (PW + GAP_X + LEFT);
        let y0 = 50.0 + (i / columns) as f64 * (PH + TOP + GAP_Y) + TOP;
        let all = panel.lines.iter().flat_map(|l| l.points.iter());
        let (mut x_min, mut x_max, mut y_min, mut y_max) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in all.filter(|(x, y)| x.is_finite() && y.is_finite()) {
            x_min = x_min.min(x);
            x_max = x_max.max(x);
            y_min = y_min.min(y);
            y_max = y_max.max(y);
        }
        if !x_min.is_finite() {
            (x_min, x_max, y_min, y_max) = (0.0, 1.0, 0.0, 1.0);
        }
        if y_max - y_min < 1e-9 {
            y_min -= 0.5;
            y_max += 0.5;
        }
        let pad = 0.05 * (y_max - y_min);
        let (y_min, y_max) = (y_min - pad, y_max + pad);
        let x_span = (x_max - x_min).max(1e-9);
        let px = |x: f64| x0 + PW * (x - x_min) / x_span;
        let py = |y: f64| y0 + PH * (1.0 - (y - y_min) / (y_max - y_min));
        let _ = writeln!(
            svg,
            r##"<rect x="{x0:.1}" y="{y0:.1}" width="{PW}" height="{PH}" fill="none" stroke="#bbbbbb"/><text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="12">{}</text>"##,
            x0 + PW / 2.0,
            y0 - 8.0,
            escape(&panel.title)
        );
        for v in [y_min + pad, (y_min + y_max) / 2.0, y_max - pad] {
            let _ = writeln!(
                svg,
                r##"<line x1="{x0:.1}" y1="{yy:.1}" x2="{:.1}" y2="{yy:.1}" stroke="#eeeeee"/><text x="{:.1}" y="{:.1}" text-anchor="end" font-size="10">{}</text>"##,
                x0 + PW,
                x0 - 4.0,
                py(v) + 3.0,
                trim(v),
                yy = py(v)
            );
        }
        for v in [x_min, x_max] {
            let _ = writeln!(
                svg,
                r#"<text x="{:.1}" y="{:.1}" text-anchor="middle" font-size="10">{}</text>"#,
                px(v),
                y0 + PH + 13.0,
                trim(v)
            );
        }
        let _ = writeln!(
            svg,
            r#"<text x="{:.1}" y="{:.1}" transform="rotate(-90 {:.1} {:.1})" text-anchor="middle" font-size="10">{}</text>"#,
            x0 - 38.0,
            y0 + PH / 2.0,
            x0 - 38.0,
            y0 + PH / 2.0,
            escape(&panel.y_label)
        );
        for (li, line) in panel.lines.iter().enumerate() {
            let step = line.points.len().div_ceil(MAX_POINTS).max(1);
            let mut d = String::new();
            for &(x, y) in line
                .points
                .iter()
                .step_by(step)
                .filter(|(x, y)| x.is_finite() && y.is_finite())
            {
                let _ = write!(d, "{:.1},{:.1} ", px(x), py(y));
            }
            let _ = writeln!(
                svg,
                r#"<polyline fill="none" stroke="{}" stroke-width="1.4" points="{}"><title>{}</title></polyline>"#,
                COLOURS[li % COLOURS.len()],
                d.trim_end(),
                escape(&line.name)
            );
        }
    }
    let legend_y = height - 14.0;
    let names: Vec<&str> = panels.first().map_or(vec![], |p| {
        p.lines.iter().map(|l| l.name.as_str()).collect()
    });
    for (li, name) in names.iter().enumerate() {
        let x = LEFT + li as f64 * 260.0;
        let _ = writeln!(
            svg,
            r#"<line x1="{x:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{}" stroke-width="3"/><text x="{:.1}" y="{legend_y:.1}">{}</text>"#,
            legend_y - 4.0,
            x + 20.0,
            legend_y - 4.0,
            COLOURS[li % COLOURS.len()],
            x + 26.0,
            escape(name)
        );
    }
    let _ = writeln!(
        svg,
        r#"<text x="{:.1}" y="{legend_y:.1}" text-anchor="end">{}</text>"#,
        width - 20.0,
        escape(x_label)
    );
    svg.push_str("</svg>\n");
    svg
}

fn trim(v: f64) -> String {
    let s = format!("{v:.2}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bars_are_drawn_to_scale_with_their_values() {
        let svg = bar_chart_svg(
            "Takeover rate",
            "%",
            &["baseline", "system"],
            &[
                BarGroup {
                    label: "L1".into(),
                    values: vec![20.0, 5.0],
                },
                BarGroup {
                    label: "L2 <x>".into(),
                    values: vec![10.0, 0.0],
                },
            ],
            None,
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(
            svg.matches("<rect x=").count(),
            4 + 2,
            "4 bars + 2 legend keys"
        );
        assert!(svg.contains("baseline: 20") && svg.contains("system: 5"));
        assert!(svg.contains("L2 &lt;x&gt;"));
        // The 20 bar is four times the height of the 5 bar.
        let height = |v: &str| -> f64 {
            let at = svg.find(&format!("<title>{v}</title>")).unwrap();
            let rect = &svg[svg[..at].rfind("<rect").unwrap()..at];
            let h = rect.split("height=\"").nth(1).unwrap();
            h[..h.find('"').unwrap()].parse().unwrap()
        };
        assert!((height("baseline: 20") / height("system: 5") - 4.0).abs() < 0.05);
    }

    #[test]
    fn a_panel_grid_draws_every_line_within_its_panel() {
        let line = |name: &str, k: f64| Line {
            name: name.into(),
            points: (0..1000)
                .map(|i| (i as f64 * 0.02, k * (i as f64 * 0.01).sin()))
                .collect(),
        };
        let panels: Vec<Panel> = (0..5)
            .map(|i| Panel {
                title: format!("w{i}"),
                y_label: "m/s".into(),
                lines: vec![line("baseline", 1.0), line("policy <2>", 2.0)],
            })
            .collect();
        let svg = panel_grid_svg("Trace", "time, s", 3, &panels);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 10);
        assert!(svg.contains("policy &lt;2&gt;"));
        // Down-sampled, and every point inside the drawing.
        let width: f64 = svg
            .split("width=\"")
            .nth(1)
            .unwrap()
            .split('"')
            .next()
            .unwrap()
            .parse()
            .unwrap();
        for poly in svg.split("points=\"").skip(1) {
            let pts: Vec<&str> = poly[..poly.find('"').unwrap()].split(' ').collect();
            assert!(pts.len() <= MAX_POINTS + 1, "{} points", pts.len());
            for p in pts {
                let (x, y) = p.split_once(',').unwrap();
                let (x, y): (f64, f64) = (x.parse().unwrap(), y.parse().unwrap());
                assert!(x >= 0.0 && x <= width && y >= 0.0, "{x},{y}");
            }
        }
    }
}
