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
}
