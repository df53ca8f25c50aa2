//! Small SVG line plots for run folders (learning curves, code usage): readable in
//! any browser, no plotting stack needed.

use std::fmt::Write;

#[derive(Debug, Clone, Default)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    /// A shaded band (x, low, high) around the line, e.g. mean +- std over seeds.
    pub band: Vec<(f64, f64, f64)>,
}

pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Plot log10(y) (for losses spanning decades); non-positive points are skipped.
    pub log_y: bool,
}

const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];
// Canvas size and margins, in pixels.
const W: f64 = 720.0;
const H: f64 = 420.0;
const LEFT: f64 = 70.0;
const RIGHT: f64 = 160.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 50.0;

fn fmt_tick(v: f64) -> String {
    if v != 0.0 && (v.abs() < 1e-2 || v.abs() >= 1e5) {
        format!("{v:.1e}")
    } else if v.abs() >= 100.0 {
        // Ticks split the range evenly; decimals of thousands say nothing.
        format!("{v:.0}")
    } else {
        format!("{v:.3}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string()
    }
}

impl LinePlot {
    pub fn to_svg(&self) -> String {
        let transform = |y: f64| if self.log_y { y.log10() } else { y };
        let points: Vec<Vec<(f64, f64)>> = self
            .series
            .iter()
            .map(|s| {
                s.points
                    .iter()
                    .filter(|(x, y)| x.is_finite() && y.is_finite() && (!self.log_y || *y > 0.0))
                    .map(|&(x, y)| (x, transform(y)))
                    .collect()
            })
            .collect();
        let bands: Vec<Vec<(f64, f64, f64)>> = self
            .series
            .iter()
            .map(|s| {
                s.band
                    .iter()
                    .filter(|(x, lo, hi)| {
                        x.is_finite()
                            && lo.is_finite()
                            && hi.is_finite()
                            && (!self.log_y || *lo > 0.0)
                    })
                    .map(|&(x, lo, hi)| (x, transform(lo), transform(hi)))
                    .collect()
            })
            .collect();
        let band_points: Vec<(f64, f64)> = bands
            .iter()
            .flatten()
            .flat_map(|&(x, lo, hi)| [(x, lo), (x, hi)])
            .collect();
        let all = points.iter().flatten().chain(band_points.iter());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(x, y) in all {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 == x0 {
            x1 = x0 + 1.0;
        }
        if y1 == y0 {
            y1 = y0 + 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        let (y0, y1) = (y0 - pad, y1 + pad);
        let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
        let sx = |x: f64| LEFT + (x - x0) / (x1 - x0) * pw;
        let sy = |y: f64| TOP + (1.0 - (y - y0) / (y1 - y0)) * ph;

        let mut svg = String::new();
        open_svg(&mut svg, &self.title, pw);
        let _ = writeln!(
            svg,
            r##"<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>"##
        );
        for i in 0..=5 {
            let (fx, fy) = (
                x0 + (x1 - x0) * i as f64 / 5.0,
                y0 + (y1 - y0) * i as f64 / 5.0,
            );
            let label_y = if self.log_y {
                fmt_tick(10f64.powf(fy))
            } else {
                fmt_tick(fy)
            };
            let _ = writeln!(
                svg,
                r##"<line x1="{LEFT}" x2="{}" y1="{y}" y2="{y}" stroke="#ddd"/><text x="{}" y="{}" text-anchor="end">{label_y}</text>"##,
                LEFT + pw,
                LEFT - 6.0,
                sy(fy) + 4.0,
                y = sy(fy)
            );
            let _ = writeln!(
                svg,
                r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
                sx(fx),
                TOP + ph + 18.0,
                fmt_tick(fx)
            );
        }
        let _ = writeln!(
            svg,
            r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#,
            LEFT + pw / 2.0,
            H - 10.0,
            escape(&self.x_label)
        );
        let y_label = if self.log_y {
            format!("{} (log scale)", self.y_label)
        } else {
            self.y_label.clone()
        };
        let _ = writeln!(
            svg,
            r#"<text transform="translate(16 {}) rotate(-90)" text-anchor="middle">{}</text>"#,
            TOP + ph / 2.0,
            escape(&y_label)
        );
        for (n, (series, pts)) in self.series.iter().zip(&points).enumerate() {
            let color = COLORS[n % COLORS.len()];
            let band = &bands[n];
            if band.len() > 1 {
                let outline: Vec<String> = band
                    .iter()
                    .map(|&(x, _, hi)| format!("{:.1},{:.1}", sx(x), sy(hi)))
                    .chain(
                        band.iter()
                            .rev()
                            .map(|&(x, lo, _)| format!("{:.1},{:.1}", sx(x), sy(lo))),
                    )
                    .collect();
                let _ = writeln!(
                    svg,
                    r#"<polygon fill="{color}" fill-opacity="0.18" stroke="none" points="{}"/>"#,
                    outline.join(" ")
                );
            }
            let path: Vec<String> = pts
                .iter()
                .map(|&(x, y)| format!("{:.1},{:.1}", sx(x), sy(y)))
                .collect();
            if path.len() == 1 {
                let _ = writeln!(
                    svg,
                    r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{color}"/>"#,
                    sx(pts[0].0),
                    sy(pts[0].1)
                );
            } else if !path.is_empty() {
                let _ = writeln!(
                    svg,
                    r#"<polyline fill="none" stroke="{color}" stroke-width="1.8" points="{}"/>"#,
                    path.join(" ")
                );
            }
            let ly = TOP + 14.0 + 18.0 * n as f64;
            let _ = writeln!(
                svg,
                r#"<line x1="{}" x2="{}" y1="{ly}" y2="{ly}" stroke="{color}" stroke-width="3"/><text x="{}" y="{}">{}</text>"#,
                W - RIGHT + 12.0,
                W - RIGHT + 32.0,
                W - RIGHT + 38.0,
                ly + 4.0,
                escape(&series.name)
            );
        }
        svg.push_str("</svg>\n");
        svg
    }
}

/// Grouped bars with error whiskers: one group per category (e.g. a metric), one
/// bar per series (e.g. an agent) holding (mean, std) for each category.
pub struct BarChart {
    pub title: String,
    pub y_label: String,
    pub categories: Vec<String>,
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

impl BarChart {
    pub fn to_svg(&self) -> String {
        let values = self
            .series
            .iter()
            .flat_map(|(_, v)| v.iter())
            .filter(|(m, s)| m.is_finite() && s.is_finite());
        let (mut y0, mut y1) = (0.0f64, 0.0f64);
        for &(m, s) in values {
            y0 = y0.min(m - s);
            y1 = y1.max(m + s);
        }
        if y1 == y0 {
            y1 = y0 + 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        let (y0, y1) = (y0 - pad, y1 + pad);
        let (pw, ph) = (W - LEFT - RIGHT, H - TOP - BOTTOM);
        let sy = |y: f64| TOP + (1.0 - (y - y0) / (y1 - y0)) * ph;
        let groups = self.categories.len().max(1) as f64;
        let bars = self.series.len().max(1) as f64;
        let group_w = pw / groups;
        let bar_w = group_w * 0.8 / bars;
        let mut svg = String::new();
        open_svg(&mut svg, &self.title, pw);
        for i in 0..=5 {
            let fy = y0 + (y1 - y0) * i as f64 / 5.0;
            let _ = writeln!(
                svg,
                r##"<line x1="{LEFT}" x2="{}" y1="{y}" y2="{y}" stroke="#ddd"/><text x="{}" y="{}" text-anchor="end">{}</text>"##,
                LEFT + pw,
                LEFT - 6.0,
                sy(fy) + 4.0,
                fmt_tick(fy),
                y = sy(fy)
            );
        }
        let _ = writeln!(
            svg,
            r##"<line x1="{LEFT}" x2="{}" y1="{y}" y2="{y}" stroke="#444"/>"##,
            LEFT + pw,
            y = sy(0.0)
        );
        for (g, category) in self.categories.iter().enumerate() {
            let gx = LEFT + group_w * g as f64 + group_w * 0.1;
            for (b, (_, values)) in self.series.iter().enumerate() {
                let Some(&(mean, std)) = values.get(g) else {
                    continue;
                };
                if !mean.is_finite() {
                    continue;
                }
                let color = COLORS[b % COLORS.len()];
                let x = gx + bar_w * b as f64;
                let (top, bottom) = (sy(mean.max(0.0)), sy(mean.min(0.0)));
                let _ = writeln!(
                    svg,
                    r#"<rect x="{x:.1}" y="{top:.1}" width="{:.1}" height="{:.1}" fill="{color}"/>"#,
                    bar_w * 0.9,
                    (bottom - top).max(0.5)
                );
                if std.is_finite() && std > 0.0 {
                    let cx = x + bar_w * 0.45;
                    let _ = writeln!(
                        svg,
                        r##"<line x1="{cx:.1}" x2="{cx:.1}" y1="{:.1}" y2="{:.1}" stroke="#222"/>"##,
                        sy(mean - std),
                        sy(mean + std)
                    );
                }
            }
            let _ = writeln!(
                svg,
                r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#,
                LEFT + group_w * (g as f64 + 0.5),
                TOP + ph + 18.0,
                escape(category)
            );
        }
        let _ = writeln!(
            svg,
            r#"<text transform="translate(16 {}) rotate(-90)" text-anchor="middle">{}</text>"#,
            TOP + ph / 2.0,
            escape(&self.y_label)
        );
        for (b, (name, _)) in self.series.iter().enumerate() {
            let ly = TOP + 14.0 + 18.0 * b as f64;
            let _ = writeln!(
                svg,
                r#"<rect x="{}" y="{}" width="14" height="10" fill="{}"/><text x="{}" y="{}">{}</text>"#,
                W - RIGHT + 12.0,
                ly - 6.0,
                COLORS[b % COLORS.len()],
                W - RIGHT + 32.0,
                ly + 4.0,
                escape(name)
            );
        }
        svg.push_str("</svg>\n");
        svg
    }
}

/// The canvas, a white background and the title centred over the plot area.
fn open_svg(svg: &mut String, title: &str, plot_width: f64) {
    let _ = writeln!(
        svg,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(svg, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        svg,
        r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
        LEFT + plot_width / 2.0,
        escape(title)
    );
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_has_a_line_per_series() {
        let plot = LinePlot {
            title: "a < b".into(),
            x_label: "epoch".into(),
            y_label: "mse".into(),
            series: vec![
                Series {
                    name: "train".into(),
                    points: vec![(0.0, 1.0), (1.0, 0.1), (2.0, 0.01)],
                    band: vec![(0.0, 0.5, 2.0), (2.0, 0.005, 0.02)],
                },
                Series {
                    name: "test".into(),
                    points: vec![(0.0, 2.0), (1.0, f64::NAN), (2.0, 0.5)],
                    ..Default::default()
                },
            ],
            log_y: true,
        };
        let svg = plot.to_svg();
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("a &lt; b") && svg.ends_with("</svg>\n"));
        assert_eq!(svg.matches("<polygon").count(), 1);
        let bars = BarChart {
            title: "scores".into(),
            y_label: "normalised".into(),
            categories: vec!["DTW_s".into(), "WD_s".into()],
            series: vec![
                ("HiMAQ".into(), vec![(0.8, 0.1), (-0.2, 0.0)]),
                ("MAQ".into(), vec![(0.7, 0.05), (f64::NAN, 0.0)]),
            ],
        };
        let svg = bars.to_svg();
        assert_eq!(
            svg.matches("<rect x=").count(),
            3 + 2,
            "three bars and two legend keys"
        );
    }

    #[test]
    fn tick_labels_stay_short() {
        assert_eq!(fmt_tick(-19786.886), "-19787");
        assert_eq!(fmt_tick(0.25), "0.25");
        assert_eq!(fmt_tick(12.5), "12.5");
        assert_eq!(fmt_tick(2.0e5), "2.0e5");
        assert_eq!(fmt_tick(0.001), "1.0e-3");
    }
}
