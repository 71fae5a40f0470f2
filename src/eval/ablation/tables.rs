//! The ablation's tables (markdown, in the published layout) and the published findings of
//! docs/method.md §6 checked against the outcomes, each a pure function of the outcomes.

use super::figures::{bin_methods, Curves};
use super::Outcome;
use crate::anchors::{Anchors, DistanceFormat};
use crate::eval::evaluate::baselines;
use crate::eval::metrics::{BinErrors, DepthMetrics};
use crate::eval::report::bin_name;
use crate::eval::svr;
use crate::head::method::Method;

/// The ablation table in the published layout (association protocol), with the baselines
/// on the same objects.
pub fn ablation_table(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| method | FPS | k | delta1 | delta2 | AbsRel | SqRel | RMSE (m) | RMSE_log | objects | steps |\n",
    );
    s += "|---|---|---|---|---|---|---|---|---|---|---|\n";
    let row = |method: &str, fps: &str, k: &str, a: &DepthMetrics, steps: &str| {
        format!(
            "| {method} | {fps} | {k} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {:.3} | {} | {steps} |\n",
            a.delta1, a.delta2, a.abs_rel, a.sq_rel, a.rmse, a.rmse_log, a.count
        )
    };
    for o in outcomes {
        s += &row(
            &o.variant.method(),
            &format!("{:.0}", o.fps),
            &o.variant.k.to_string(),
            &o.report.association,
            &o.steps.to_string(),
        );
    }
    if let Some(first) = outcomes.first() {
        for (key, label) in baselines() {
            if let Some(m) = first.report.baselines.get(key) {
                s += &row(label, "-", "-", m, "-");
            }
        }
    }
    s
}

/// The detection protocol's moderate-difficulty metrics of every variant.
pub fn detection_table(outcomes: &[Outcome]) -> String {
    let mut s = String::from(
        "| method | k | precision | recall | AP all points, IoU 0.5 | AP R40, IoU 0.5 | AP R40, IoU 0.7 | delta1 | AbsRel | RMSE (m) | matched |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for o in outcomes {
        if let Some(d) = o.report.detection.get("moderate") {
            let m = &d.depth;
            s += &format!(
                "| {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.2} | {} |\n",
                o.variant.method(),
                o.variant.k,
                d.precision,
                d.recall,
                d.ap_all_points_iou50,
                d.ap_r40_iou50,
                d.ap_r40_iou70,
                m.delta1,
                m.abs_rel,
                m.rmse,
                m.count
            );
        }
    }
    s
}

/// The anchor distances of one k and format.
#[derive(Debug, Clone, PartialEq)]
pub struct AnchorSpan {
    /// Clusters.
    pub k: usize,
    /// The clustering's format.
    pub format: DistanceFormat,
    /// The anchor distances in metres, ascending.
    pub distances: Vec<f64>,
}

impl AnchorSpan {
    /// The anchor distances of `anchors`, clustered for `k` in `format`.
    pub fn of(k: usize, format: DistanceFormat, anchors: &Anchors) -> Self {
        AnchorSpan {
            k,
            format,
            distances: anchors
                .distance_clusters
                .iter()
                .map(|c| c.distance)
                .collect(),
        }
    }

    /// The nearest anchor distance (0 without anchors).
    pub fn nearest(&self) -> f64 {
        self.distances.first().copied().unwrap_or(0.0)
    }

    /// The farthest anchor distance (0 without anchors).
    pub fn farthest(&self) -> f64 {
        self.distances.last().copied().unwrap_or(0.0)
    }

    /// Metres from the nearest anchor to the farthest.
    pub fn span(&self) -> f64 {
        self.farthest() - self.nearest()
    }
}

/// Every k and format's anchor distances, their span and the farthest over the nearest.
pub fn anchors_table(spans: &[AnchorSpan]) -> String {
    let mut s = String::from(
        "| k | format | anchor distances (m) | span (m) | farthest / nearest |\n|---|---|---|---|---|\n",
    );
    for a in spans {
        let list: Vec<String> = a.distances.iter().map(|x| format!("{x:.1}")).collect();
        s += &format!(
            "| {} | {} | {} | {:.1} | {:.2} |\n",
            a.k,
            a.format,
            list.join(", "),
            a.span(),
            a.farthest() / a.nearest()
        );
    }
    s
}

/// A variant's own error bins (association protocol).
fn model_bins(o: &Outcome) -> &[BinErrors] {
    o.report.bins.get("model").map_or(&[], Vec::as_slice)
}

/// `bins.md`: for each of `ks`, the mean |z error| per distance bin of
/// [`bin_methods`].
pub fn bins_tables(ks: &[usize], outcomes: &[Outcome]) -> String {
    let curves: Vec<Curves> = outcomes.iter().map(Curves::of).collect();
    let mut s = String::new();
    for &k in ks {
        s += &bins_table(k, &bin_methods(k, &curves));
        s += "\n";
    }
    s
}

/// Mean absolute z error per distance bin of `methods` at `k`, with the objects per bin.
fn bins_table(k: usize, methods: &[(String, &[BinErrors])]) -> String {
    let Some((_, first)) = methods.first() else {
        return String::new();
    };
    let mut s = format!("k = {k}: mean |z error| (m) by true depth\n\n| method |");
    for b in first.iter() {
        s += &format!(" {} |", bin_name(b));
    }
    s += "\n|---|";
    s += &"---|".repeat(first.len());
    s += "\n| objects |";
    for b in first.iter() {
        s += &format!(" {} |", b.count);
    }
    s += "\n";
    for (name, bins) in methods {
        s += &format!("| {name} |");
        for b in bins.iter() {
            s += &format!(" {:.2} |", b.z.mean_abs);
        }
        s += "\n";
    }
    s
}

/// Mean |z error| of `bins` over objects in `[lo, hi)` metres of true depth.
fn mean_z_error(bins: &[BinErrors], lo: f64, hi: f64) -> f64 {
    let (sum, n) = bins
        .iter()
        .filter(|b| b.lo >= lo && b.hi <= hi)
        .fold((0.0, 0usize), |(s, n), b| {
            (s + b.z.mean_abs * b.count as f64, n + b.count)
        });
    sum / n.max(1) as f64
}

/// How much a variant's error grows with distance: its mean |z error| at 40 m and beyond
/// minus that under 20 m (association protocol).
fn error_growth(o: &Outcome) -> f64 {
    let bins = model_bins(o);
    mean_z_error(bins, 40.0, f64::INFINITY) - mean_z_error(bins, 0.0, 20.0)
}

/// Whether a variant is one of the two 2D-anchor baselines of docs/method.md §6.
fn is_2d_anchors(kind: Method) -> bool {
    matches!(kind, Method::BoxNoPrior | Method::BoxMean)
}

/// For each k and format, whether anchor distance's `measure` is below both 2D-anchor
/// variants' (the lower of them), a line each and an overall line.
fn anchor_distance_below_2d(
    outcomes: &[Outcome],
    ks: &[usize],
    measure: impl Fn(&Outcome) -> f64,
    what: &str,
    against: &str,
) -> String {
    let mut s = String::new();
    let mut all = true;
    for &k in ks {
        let of_k: Vec<&Outcome> = outcomes.iter().filter(|o| o.variant.k == k).collect();
        let best_2d = of_k
            .iter()
            .filter(|o| is_2d_anchors(o.variant.kind))
            .map(|o| measure(o))
            .fold(f64::INFINITY, f64::min);
        for o in of_k
            .iter()
            .filter(|o| o.variant.kind == Method::AnchorDistance)
        {
            let held = measure(o) < best_2d;
            all &= held;
            s += &format!(
                "   - k = {k}, {}: {what} {:.2} m against {against} {:.2} m: {}\n",
                o.variant.format,
                measure(o),
                best_2d,
                verdict(held)
            );
        }
    }
    s + &format!("   - overall: {}\n", verdict(all))
}

fn verdict(held: bool) -> &'static str {
    if held {
        "**held**"
    } else {
        "**not held**"
    }
}

/// Each published finding of docs/method.md §6 checked against the outcomes and the anchors: what
/// was compared and whether it held.
pub fn findings(outcomes: &[Outcome], anchor_spans: &[AnchorSpan]) -> String {
    let mut s = String::new();
    let ks: Vec<usize> = {
        let mut ks: Vec<usize> = outcomes
            .iter()
            .filter(|o| o.variant.kind != Method::Projection3d)
            .map(|o| o.variant.k)
            .collect();
        ks.dedup();
        ks
    };
    let rmse = |o: &Outcome| o.report.association.rmse;
    s += "1. Anchor distance has a lower RMSE than both 2D-anchor variants at every k:\n";
    s += &anchor_distance_below_2d(outcomes, &ks, rmse, "RMSE", "the better 2D variant's");
    s += "2. The error falls as k grows (RMSE at each k, in the order given):\n";
    let mut all = true;
    // 3D proj is trained at one k only.
    let mut names: Vec<String> = outcomes
        .iter()
        .filter(|o| o.variant.kind != Method::Projection3d)
        .map(|o| o.variant.method())
        .collect();
    names.sort();
    names.dedup();
    for name in &names {
        let series: Vec<(usize, f64)> = outcomes
            .iter()
            .filter(|o| &o.variant.method() == name)
            .map(|o| (o.variant.k, rmse(o)))
            .collect();
        let held = series.windows(2).all(|w| w[1].1 < w[0].1);
        all &= held;
        let text: Vec<String> = series
            .iter()
            .map(|(k, r)| format!("k={k}: {r:.2} m"))
            .collect();
        s += &format!("   - {name}: {}: {}\n", text.join(", "), verdict(held));
    }
    s += &format!("   - overall: {}\n", verdict(all));
    s += "3. The error of anchor distance grows less with distance than the others' (mean |z \
          error| at 40 m and beyond minus that under 20 m, association protocol):\n";
    s += &anchor_distance_below_2d(outcomes, &ks, error_growth, "grows", "at least");
    s += "4. The squared format spans the widest range of anchor distances (metres from the \
          nearest anchor to the farthest; their ratio in brackets):\n";
    let mut all = true;
    let mut ks_with_spans: Vec<usize> = anchor_spans.iter().map(|r| r.k).collect();
    ks_with_spans.dedup();
    for k in ks_with_spans {
        let of_k: Vec<&AnchorSpan> = anchor_spans.iter().filter(|r| r.k == k).collect();
        let Some(squared) = of_k.iter().find(|r| r.format == DistanceFormat::Squared) else {
            continue;
        };
        let held = of_k
            .iter()
            .all(|r| r.format == DistanceFormat::Squared || r.span() < squared.span());
        all &= held;
        let text: Vec<String> = of_k
            .iter()
            .map(|r| {
                format!(
                    "{} {:.1}-{:.1} m = {:.1} m ({:.2}x)",
                    r.format,
                    r.nearest(),
                    r.farthest(),
                    r.span(),
                    r.farthest() / r.nearest()
                )
            })
            .collect();
        s += &format!("   - k = {k}: {}: {}\n", text.join(", "), verdict(held));
    }
    s += &format!("   - overall: {}\n", verdict(all));
    if let Some(svr_rmse) = outcomes
        .first()
        .and_then(|o| o.report.baselines.get(svr::KEY))
        .map(|m| m.rmse)
    {
        s += "5. Anchor distance has a lower RMSE than the SVR on the true 2D boxes (Gokce et \
              al., 2015) at every k:\n";
        let mut all = true;
        for o in outcomes
            .iter()
            .filter(|o| o.variant.kind == Method::AnchorDistance)
        {
            let held = rmse(o) < svr_rmse;
            all &= held;
            s += &format!(
                "   - k = {}, {}: RMSE {:.2} m against the SVR's {svr_rmse:.2} m: {}\n",
                o.variant.k,
                o.variant.format,
                rmse(o),
                verdict(held)
            );
        }
        s += &format!("   - overall: {}\n", verdict(all));
    }
    if let Some(projection) = outcomes
        .iter()
        .find(|o| o.variant.kind == Method::Projection3d)
    {
        let k = projection.variant.k;
        s += &format!(
            "6. 3D proj's error grows with distance faster than anchor distance's (the growth of \
             3., at 3D proj's k = {k}):\n"
        );
        let mut all = true;
        for o in outcomes
            .iter()
            .filter(|o| o.variant.kind == Method::AnchorDistance && o.variant.k == k)
        {
            let (theirs, ours) = (error_growth(projection), error_growth(o));
            let held = theirs > ours;
            all &= held;
            s += &format!(
                "   - {}: 3D proj grows {theirs:.2} m against {ours:.2} m: {}\n",
                o.variant.format,
                verdict(held)
            );
        }
        s += &format!("   - overall: {}\n", verdict(all));
    }
    s
}

/// `results.json`: every outcome's method, k, variant, format, frames per second, steps and
/// metrics document.
pub fn results_json(outcomes: &[Outcome]) -> String {
    let json: Vec<serde_json::Value> = outcomes
        .iter()
        .map(|o| {
            serde_json::json!({
                "method": o.variant.method(), "k": o.variant.k, "variant": o.variant.kind.name(),
                "format": o.variant.format.to_string(), "fps": o.fps, "steps": o.steps,
                "metrics": o.report.to_json(Some(o.fps)),
            })
        })
        .collect();
    serde_json::to_string_pretty(&json).expect("JSON values with string keys") + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::ablation::{variants, Variant};
    use crate::eval::metrics::AxisError;

    /// Bins of 10 m up to 60 m and one beyond, `count` objects each, the mean |z error| of
    /// a bin `near` below 20 m, `far` from 40 m on and their mean between.
    fn bins(count: usize, near: f64, far: f64) -> Vec<BinErrors> {
        let edges = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, f64::INFINITY];
        edges
            .windows(2)
            .map(|w| BinErrors {
                lo: w[0],
                hi: w[1],
                count,
                x: AxisError::default(),
                z: AxisError {
                    mean_abs: match w[0] {
                        lo if lo < 20.0 => near,
                        lo if lo >= 40.0 => far,
                        _ => (near + far) / 2.0,
                    },
                    ..AxisError::default()
                },
            })
            .collect()
    }

    /// An outcome of `variant` with association RMSE `rmse` and the error growth of
    /// `bins(2, 1.0, 1.0 + growth)`.
    fn outcome(variant: Variant, rmse: f64, growth: f64) -> Outcome {
        let mut o = Outcome {
            variant,
            report: Default::default(),
            fps: 123.4,
            steps: 50,
        };
        o.report.association = DepthMetrics {
            count: 10,
            delta1: 0.9,
            delta2: 0.95,
            delta3: 0.99,
            abs_rel: 0.1234,
            sq_rel: 0.5,
            rmse,
            rmse_log: 0.2,
        };
        o.report
            .bins
            .insert("model".into(), bins(2, 1.0, 1.0 + growth));
        o
    }

    /// k = 1 and 2, the squared format: the 2D variants at RMSE 5 and 4 (k = 1) and 4 and 3
    /// (k = 2), anchor distance at `ad` per k, every growth 2 m but anchor distance's 1 m
    /// and 3D proj's 3 m (RMSE 6); the SVR at RMSE 3.5.
    fn outcomes(ad: [f64; 2]) -> Vec<Outcome> {
        let mut out: Vec<Outcome> = variants(&[1, 2], &[DistanceFormat::Squared])
            .into_iter()
            .map(|v| {
                let k = v.k;
                match v.kind {
                    Method::BoxNoPrior => outcome(v, 6.0 - k as f64, 2.0),
                    Method::BoxMean => outcome(v, 5.0 - k as f64, 2.0),
                    Method::AnchorDistance => outcome(v, ad[k - 1], 1.0),
                    Method::Projection3d => outcome(v, 6.0, 3.0),
                }
            })
            .collect();
        let svr = DepthMetrics {
            rmse: 3.5,
            count: 10,
            ..DepthMetrics::default()
        };
        out[0].report.baselines.insert(svr::KEY.into(), svr);
        out
    }

    fn span(k: usize, format: DistanceFormat, distances: &[f64]) -> AnchorSpan {
        AnchorSpan {
            k,
            format,
            distances: distances.to_vec(),
        }
    }

    #[test]
    fn a_row_of_the_ablation_table_has_every_metric_at_its_precision() {
        let outcomes = outcomes([3.0, 2.5]);
        let table = ablation_table(&outcomes);
        let lines: Vec<&str> = table.lines().collect();
        // Header, rule, 7 variants, the SVR.
        assert_eq!(lines.len(), 2 + 7 + 1, "{table}");
        assert_eq!(
            lines[4],
            "| anchor distance (squared) | 123 | 1 | 0.900 | 0.950 | 0.123 | 0.500 | 3.00 | 0.200 \
             | 10 | 50 |"
        );
        assert_eq!(
            lines[9],
            "| SVR (true box) | - | - | 0.000 | 0.000 | 0.000 | 0.000 | 3.50 | 0.000 | 10 | - |"
        );
    }

    #[test]
    fn findings_say_held_where_anchor_distance_is_better_and_not_where_it_is_not() {
        let spans = [
            span(1, DistanceFormat::Normal, &[10.0, 30.0]),
            span(1, DistanceFormat::Squared, &[8.0, 40.0]),
        ];
        let text = findings(&outcomes([3.0, 2.5]), &spans);
        assert!(
            text.contains(
                "   - k = 1, squared: RMSE 3.00 m against the better 2D variant's 4.00 m: \
                 **held**\n"
            ),
            "{text}"
        );
        assert_eq!(text.matches("overall").count(), 6, "{text}");
        assert!(!text.contains("not held"), "{text}");
        assert!(
            text.contains(
                "   - k = 1: normal 10.0-30.0 m = 20.0 m (3.00x), squared 8.0-40.0 m = 32.0 m \
                 (5.00x): **held**"
            ),
            "{text}"
        );
        assert!(
            text.contains("   - squared: 3D proj grows 3.00 m against 1.00 m: **held**"),
            "{text}"
        );

        // Anchor distance worse than the 2D variants at k = 2 and not falling with k; the
        // normal format's anchors wider than the squared ones'.
        let spans = [
            span(1, DistanceFormat::Normal, &[5.0, 50.0]),
            span(1, DistanceFormat::Squared, &[8.0, 40.0]),
        ];
        let text = findings(&outcomes([3.0, 3.2]), &spans);
        assert!(
            text.contains(
                "   - k = 2, squared: RMSE 3.20 m against the better 2D variant's 3.00 m: \
                 **not held**\n   - overall: **not held**\n2."
            ),
            "{text}"
        );
        assert!(
            text.contains("   - anchor distance (squared): k=1: 3.00 m, k=2: 3.20 m: **not held**"),
            "{text}"
        );
        assert!(text.contains("(5.00x): **not held**"), "{text}");
        // The SVR (3.5 m) is beaten at both k still.
        assert!(
            text.contains("   - k = 2, squared: RMSE 3.20 m against the SVR's 3.50 m: **held**"),
            "{text}"
        );
    }

    #[test]
    fn the_error_growth_weighs_bins_by_their_objects() {
        let mut b = bins(2, 1.0, 4.0);
        // A single object at 60 m and beyond with 10 m of error.
        b[6].count = 1;
        b[6].z.mean_abs = 10.0;
        // (2 * 4 + 2 * 4 + 1 * 10) / 5 objects.
        assert!((mean_z_error(&b, 40.0, f64::INFINITY) - 26.0 / 5.0).abs() < 1e-12);
        assert_eq!(mean_z_error(&b, 0.0, 20.0), 1.0);
        assert_eq!(mean_z_error(&[], 0.0, 20.0), 0.0);
    }

    #[test]
    fn the_bins_table_lists_every_bin_with_its_objects() {
        let outcomes = outcomes([3.0, 2.5]);
        let text = bins_tables(&[2], &outcomes);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "k = 2: mean |z error| (m) by true depth");
        assert_eq!(
            lines[2],
            "| method | 0-10 m | 10-20 m | 20-30 m | 30-40 m | 40-50 m | 50-60 m | 60+ m |"
        );
        assert_eq!(lines[4], "| objects | 2 | 2 | 2 | 2 | 2 | 2 | 2 |");
        // The k = 2 variants, then 3D proj.
        assert_eq!(
            lines[5],
            "| 2D anchors, no distance prior | 1.00 | 1.00 | 2.00 | 2.00 | 3.00 | 3.00 | 3.00 |"
        );
        assert!(
            lines[8].starts_with("| 3D proj (fitted 3D box) | 1.00 |"),
            "{text}"
        );
        assert_eq!(lines.len(), 9 + 1, "{text}");
    }

    #[test]
    fn the_anchors_table_gives_the_span_and_ratio() {
        let table = anchors_table(&[span(3, DistanceFormat::Log, &[5.0, 12.5, 20.0])]);
        assert_eq!(
            table.lines().nth(2),
            Some("| 3 | log | 5.0, 12.5, 20.0 | 15.0 | 4.00 |")
        );
    }

    #[test]
    fn results_name_each_variant_and_carry_its_metrics() {
        let json: serde_json::Value =
            serde_json::from_str(&results_json(&outcomes([3.0, 2.5]))).unwrap();
        let last = &json.as_array().unwrap()[6];
        assert_eq!(last["variant"], "3d-proj");
        assert_eq!(last["method"], "3D proj (fitted 3D box)");
        assert_eq!(last["k"], 2);
        assert_eq!(last["steps"], 50);
        assert_eq!(last["metrics"]["association"]["rmse"], 6.0);
        assert_eq!(last["metrics"]["fps"], 123.4);
    }
}
