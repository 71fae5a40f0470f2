//! The ablation's error and speed figures, drawn from what each variant's evaluation keeps in
//! `results.json` (its error bins, RMSE and speed), so that they can be drawn again from that
//! file alone ([`redraw`]) when the figure code changes, without training or evaluating.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use super::workflow::{create_dir, save_png};
use super::{AblationError, Outcome};
use crate::eval::evaluate::baselines;
use crate::eval::metrics::BinErrors;
use crate::head::method::Method;
use crate::picture::figures::{error_against_distance, rmse_against_fps, Axis, SpeedPoint};

/// What the figures and `bins.md` need of one variant.
#[derive(Debug, Clone, PartialEq)]
pub struct Curves {
    /// The variant's name in tables and legends ([`super::Variant::method`]).
    pub method: String,
    /// Its predictors per cell.
    pub k: usize,
    /// Whether it is the 3D-projection network (trained at one k, drawn beside every k's).
    pub projection: bool,
    /// Frames per second of a batch-1 forward.
    pub fps: f64,
    /// Depth RMSE, metres (association protocol).
    pub rmse: f64,
    /// Error bins by estimator: `model` (the variant's own) and the baselines' keys.
    pub bins: BTreeMap<String, Vec<BinErrors>>,
}

impl Curves {
    /// Those of a trained and evaluated variant.
    pub fn of(o: &Outcome) -> Self {
        Self {
            method: o.variant.method(),
            k: o.variant.k,
            projection: o.variant.kind == Method::Projection3d,
            fps: o.fps,
            rmse: o.report.association.rmse,
            bins: o.report.bins.clone(),
        }
    }

    /// Those of every variant in a `results.json` ([`super::tables::results_json`]); `path`
    /// names the file in errors.
    pub fn from_results(json: &str, path: &Path) -> Result<Vec<Self>, AblationError> {
        #[derive(serde::Deserialize)]
        struct Entry {
            method: String,
            k: usize,
            variant: String,
            fps: f64,
            metrics: Metrics,
        }
        #[derive(serde::Deserialize)]
        struct Metrics {
            association: Rmse,
            #[serde(default)]
            bins: BTreeMap<String, Vec<BinErrors>>,
        }
        #[derive(serde::Deserialize)]
        struct Rmse {
            rmse: f64,
        }
        let entries: Vec<Entry> =
            serde_json::from_str(json).map_err(|error| AblationError::Json {
                path: path.to_path_buf(),
                error,
            })?;
        Ok(entries
            .into_iter()
            .map(|e| Self {
                method: e.method,
                k: e.k,
                projection: e.variant == Method::Projection3d.name(),
                fps: e.fps,
                rmse: e.metrics.association.rmse,
                bins: e.metrics.bins,
            })
            .collect())
    }

    /// The variant's own error bins.
    pub fn model_bins(&self) -> &[BinErrors] {
        self.bins.get("model").map_or(&[], Vec::as_slice)
    }
}

/// The error bins of every variant of `k`, then 3D proj's (trained at one k, it is shown
/// beside every k's variants, as the baselines are), then the baselines' (from the first
/// variant of `k`): what `bins.md` and the error figures of `k` show.
pub fn bin_methods(k: usize, curves: &[Curves]) -> Vec<(String, &[BinErrors])> {
    let mut methods: Vec<(String, &[BinErrors])> = curves
        .iter()
        .filter(|c| c.k == k && !c.projection)
        .chain(curves.iter().filter(|c| c.projection))
        .map(|c| (c.method.clone(), c.model_bins()))
        .collect();
    if let Some(c) = curves.iter().find(|c| c.k == k) {
        for (key, label) in baselines() {
            if let Some(b) = c.bins.get(key) {
                methods.push((label.to_string(), b.as_slice()));
            }
        }
    }
    methods
}

/// Draws into `figures` each of `ks`' x and z errors against distance
/// (`{x,z}_error_k{k}.png`) and the RMSE against frames per second of every variant
/// (`rmse_fps.png`); returns the files written.
pub fn draw(
    figures: &Path,
    ks: &[usize],
    curves: &[Curves],
) -> Result<Vec<PathBuf>, AblationError> {
    create_dir(figures)?;
    let mut written = Vec::new();
    let mut save = |image: &image::RgbImage, name: String| {
        let path = figures.join(name);
        save_png(image, &path)?;
        written.push(path);
        Ok::<_, AblationError>(())
    };
    for &k in ks {
        let methods = bin_methods(k, curves);
        let named: Vec<(&str, &[BinErrors])> =
            methods.iter().map(|(n, b)| (n.as_str(), *b)).collect();
        for (axis, name) in [(Axis::X, "x"), (Axis::Z, "z")] {
            let title = format!("{name} error against distance, k = {k}");
            save(
                &error_against_distance(&title, &named, axis),
                format!("{name}_error_k{k}.png"),
            )?;
        }
    }
    let mut by_method: Vec<(&str, Vec<SpeedPoint>)> = Vec::new();
    for c in curves {
        let point = SpeedPoint {
            k: c.k,
            fps: c.fps,
            rmse: c.rmse,
        };
        match by_method.iter_mut().find(|(m, _)| *m == c.method) {
            Some((_, points)) => points.push(point),
            None => by_method.push((&c.method, vec![point])),
        }
    }
    save(
        &rmse_against_fps(
            "RMSE against frames per second (batch 1, one point per k)",
            &by_method,
        ),
        "rmse_fps.png".into(),
    )?;
    Ok(written)
}

/// Draws the error and speed figures of an ablation's output folder `out` again from its
/// `results.json` into `out/figures` (the bird's-eye views need the models and are left as
/// they are); returns the files written.
pub fn redraw(out: &Path) -> Result<Vec<PathBuf>, AblationError> {
    let path = out.join("results.json");
    let json = std::fs::read_to_string(&path).map_err(|error| AblationError::Io {
        action: "reading",
        path: path.clone(),
        error,
    })?;
    let curves = Curves::from_results(&json, &path)?;
    let mut ks: Vec<usize> = curves
        .iter()
        .filter(|c| !c.projection)
        .map(|c| c.k)
        .collect();
    ks.sort_unstable();
    ks.dedup();
    draw(&out.join("figures"), &ks, &curves)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::AxisError;

    fn bins(mean_abs: f64) -> Vec<BinErrors> {
        (0..6)
            .map(|i| BinErrors {
                lo: 10.0 * i as f64,
                // The last bin is open: `null` in JSON.
                hi: if i == 5 {
                    f64::INFINITY
                } else {
                    10.0 * (i + 1) as f64
                },
                count: 10,
                x: AxisError::default(),
                z: AxisError {
                    mean_abs: mean_abs * (i + 1) as f64,
                    ..AxisError::default()
                },
            })
            .collect()
    }

    fn results(entries: &[(&str, usize, &str, f64)]) -> String {
        let json: Vec<serde_json::Value> = entries
            .iter()
            .map(|&(method, k, variant, error)| {
                serde_json::json!({
                    "method": method, "k": k, "variant": variant, "format": "normal",
                    "fps": 30.0 + k as f64, "steps": 10,
                    "metrics": {
                        "association": { "rmse": error },
                        "bins": { "model": bins(error), "pinhole": bins(9.0) },
                    },
                })
            })
            .collect();
        serde_json::to_string(&json).unwrap()
    }

    #[test]
    fn results_read_back_into_each_variants_curves() {
        let json = results(&[
            ("anchor distance (normal)", 3, "anchor-distance", 2.0),
            ("3D proj (fitted 3D box)", 3, "3d-proj", 5.0),
        ]);
        let curves = Curves::from_results(&json, Path::new("r.json")).unwrap();
        assert_eq!(curves.len(), 2);
        assert_eq!(
            (curves[0].k, curves[0].projection, curves[0].rmse),
            (3, false, 2.0)
        );
        assert!(curves[1].projection);
        assert_eq!(curves[0].model_bins(), bins(2.0).as_slice());
        let err = Curves::from_results("[{\"method\": 1}]", Path::new("r.json")).unwrap_err();
        assert!(err.to_string().starts_with("r.json: "), "{err}");
    }

    #[test]
    fn each_ks_methods_are_its_variants_then_3d_proj_then_the_baselines() {
        let json = results(&[
            ("a", 3, "anchor-distance", 1.0),
            ("b", 5, "anchor-distance", 2.0),
            ("3D proj (fitted 3D box)", 5, "3d-proj", 3.0),
        ]);
        let curves = Curves::from_results(&json, Path::new("r.json")).unwrap();
        let names: Vec<String> = bin_methods(3, &curves).into_iter().map(|m| m.0).collect();
        assert_eq!(
            names,
            ["a", "3D proj (fitted 3D box)", "pinhole (true box)"]
        );
        let five = bin_methods(5, &curves);
        assert_eq!(five[0].0, "b");
        assert_eq!(five[0].1[0].z.mean_abs, 2.0);
    }

    #[test]
    fn redraw_writes_every_ks_figures_and_the_speed_figure_from_results_alone() {
        let out = std::env::temp_dir().join(format!("anchordist-redraw-{}", std::process::id()));
        std::fs::create_dir_all(&out).unwrap();
        let missing = redraw(&out).unwrap_err();
        assert!(missing.to_string().contains("results.json"), "{missing}");
        let json = results(&[
            ("a", 3, "anchor-distance", 1.0),
            ("a", 5, "anchor-distance", 0.5),
            ("3D proj (fitted 3D box)", 5, "3d-proj", 3.0),
        ]);
        std::fs::write(out.join("results.json"), json).unwrap();
        let written = redraw(&out).unwrap();
        let names: Vec<String> = written
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(
            names,
            [
                "x_error_k3.png",
                "z_error_k3.png",
                "x_error_k5.png",
                "z_error_k5.png",
                "rmse_fps.png"
            ]
        );
        for path in &written {
            let image = image::open(path).unwrap();
            assert!(
                image.width() >= 400 && image.height() >= 300,
                "{}",
                path.display()
            );
        }
        std::fs::remove_dir_all(&out).unwrap();
    }
}
