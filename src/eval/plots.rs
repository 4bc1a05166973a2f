//! Precision-vs-threshold curves (the paper's per-category figure) as SVG: the fraction of ground-truth
//! objects whose error is within each threshold of the method §7 sweeps (position, orientation, F@1cm), one
//! line per category plus "all". Drawn directly as SVG (text needs no font rasterizer); a PNG needs a
//! raster backend with fonts, which this build does not carry.

use std::collections::BTreeMap;

use super::pose::{DEGREE_SWEEP, FSCORE_SWEEP, POSITION_SWEEP_M};
use super::scene::SceneEvaluation;
use crate::markup::escape_xml;

/// Size of a plot, pixels.
const WIDTH: f64 = 420.0;
const HEIGHT: f64 = 300.0;
const MARGIN: f64 = 48.0;
const COLORS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#000000",
];

/// Errors of one matched object: position (m), orientation (°), F@1cm if computed.
type ObjectErrors = (f64, f64, Option<f64>);

/// One curve: label and (threshold, precision) points.
pub type Curve = (String, Vec<(f64, f64)>);

/// An SVG line plot of `curves` with x from `x_range`, precision on y in [0, 1].
pub fn line_plot_svg(title: &str, x_label: &str, x_range: (f64, f64), curves: &[Curve]) -> String {
    let (x0, x1) = x_range;
    let px = |x: f64| MARGIN + (x - x0) / (x1 - x0).max(1e-12) * (WIDTH - 2.0 * MARGIN);
    let py = |y: f64| HEIGHT - MARGIN - y * (HEIGHT - 2.0 * MARGIN);
    let (title, x_label) = (escape_xml(title), escape_xml(x_label));
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{WIDTH}\" height=\"{HEIGHT}\" font-family=\"sans-serif\" font-size=\"11\">\n<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{}\" y=\"16\" text-anchor=\"middle\" font-size=\"13\">{title}</text>\n",
        WIDTH / 2.0
    );
    for k in 0..=5 {
        let y = k as f64 / 5.0;
        s += &format!(
            "<line x1=\"{MARGIN}\" y1=\"{0:.1}\" x2=\"{1:.1}\" y2=\"{0:.1}\" stroke=\"#ddd\"/><text x=\"{2:.1}\" y=\"{3:.1}\" text-anchor=\"end\">{y:.1}</text>\n",
            py(y),
            WIDTH - MARGIN,
            MARGIN - 4.0,
            py(y) + 4.0
        );
        let x = x0 + (x1 - x0) * k as f64 / 5.0;
        s += &format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>\n",
            px(x),
            HEIGHT - MARGIN + 14.0,
            if x1 - x0 >= 5.0 {
                format!("{x:.0}")
            } else {
                format!("{x:.2}")
            }
        );
    }
    s += &format!(
        "<rect x=\"{MARGIN}\" y=\"{MARGIN}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"none\" stroke=\"black\"/>\n<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{x_label}</text>\n<text x=\"12\" y=\"{:.1}\" transform=\"rotate(-90 12 {:.1})\" text-anchor=\"middle\">precision</text>\n",
        WIDTH - 2.0 * MARGIN,
        HEIGHT - 2.0 * MARGIN,
        WIDTH / 2.0,
        HEIGHT - 12.0,
        HEIGHT / 2.0,
        HEIGHT / 2.0
    );
    for (i, (label, points)) in curves.iter().enumerate() {
        let color = COLORS[i % COLORS.len()];
        let path: Vec<String> = points
            .iter()
            .map(|(x, y)| format!("{:.1},{:.1}", px(*x), py(*y)))
            .collect();
        s += &format!(
            "<polyline points=\"{}\" fill=\"none\" stroke=\"{color}\" stroke-width=\"2\"/>\n<text x=\"{:.1}\" y=\"{:.1}\" fill=\"{color}\">{label}</text>\n",
            path.join(" "),
            WIDTH - MARGIN + 4.0,
            MARGIN + 12.0 + 14.0 * i as f64,
            label = escape_xml(label)
        );
    }
    s += "</svg>\n";
    s
}

/// The three sweep plots (position in cm, orientation in degrees, F@1cm) of a set of evaluations, as
/// (file stem, SVG).
pub fn sweep_plots(evaluations: &[&SceneEvaluation]) -> Vec<(String, String)> {
    // Per category: (position m, orientation deg, F) of matched objects, and the number of GT objects.
    let mut groups: BTreeMap<String, (Vec<ObjectErrors>, usize)> = BTreeMap::new();
    for e in evaluations {
        for m in &e.matched {
            for key in [m.category.clone(), "all".to_string()] {
                let g = groups.entry(key).or_default();
                g.0.push((
                    m.position_error_m,
                    m.orientation_error_deg,
                    m.shape.map(|s| s.fscore_1cm),
                ));
                g.1 += 1;
            }
        }
        for m in &e.missed {
            for key in [m.category.clone(), "all".to_string()] {
                groups.entry(key).or_default().1 += 1;
            }
        }
    }
    let curves = |f: &dyn Fn(&ObjectErrors, f64) -> bool, sweep: &[f64], scale: f64| {
        groups
            .iter()
            .map(|(name, (errors, total))| {
                let points = sweep
                    .iter()
                    .map(|&t| {
                        let ok = errors.iter().filter(|e| f(e, t)).count();
                        (t * scale, ok as f64 / (*total).max(1) as f64)
                    })
                    .collect();
                (name.clone(), points)
            })
            .collect::<Vec<Curve>>()
    };
    vec![
        (
            "precision_position".into(),
            line_plot_svg(
                "position",
                "threshold (cm)",
                (0.0, 5.0),
                &curves(&|e, t| e.0 <= t, &POSITION_SWEEP_M, 100.0),
            ),
        ),
        (
            "precision_orientation".into(),
            line_plot_svg(
                "orientation",
                "threshold (°)",
                (0.0, 20.0),
                &curves(&|e, t| e.1 <= t, &DEGREE_SWEEP, 1.0),
            ),
        ),
        (
            "precision_fscore".into(),
            line_plot_svg(
                "F@1cm",
                "threshold",
                (0.0, 1.0),
                &curves(&|e, t| e.2.is_some_and(|f| f >= t), &FSCORE_SWEEP, 1.0),
            ),
        ),
    ]
}
