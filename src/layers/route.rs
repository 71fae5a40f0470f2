//! Darknet's `[route]`: the outputs of earlier layers concatenated along channels.
//! Shapes: `[n, c_i, h, w]` for each source -> `[n, sum c_i, h, w]`.

use super::{
    expect_same, shape_error, Backward, BuildContext, CfgContext, Earlier, Features, Forward,
    LayerKind, LayerOps, OnnxContext,
};
use crate::config::cfg::Section;
use crate::config::values::{bad, check_keys, missing};
use crate::config::ConfigError;
use crate::tensor::{shape_string, Shape, ShapeError, Tensor};
use anchordist_weights::onnx::{Attribute, Node};

/// The most layers one route may concatenate (Darknet's own configs use at most four); a
/// fixed bound lets the forward gather its sources without allocating.
pub const MAX_ROUTE_SOURCES: usize = 8;

/// A route's specification: its sources, negative ones counting back from the route, others
/// absolute, as in Darknet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RouteSpec {
    /// The sources.
    pub layers: Vec<isize>,
}

impl RouteSpec {
    /// The sources as absolute indices, for the route at `index`.
    fn absolute(&self, index: usize) -> Vec<isize> {
        self.layers
            .iter()
            .map(|&s| if s < 0 { index as isize + s } else { s })
            .collect()
    }

    /// The sources as absolute indices of distinct earlier layers, checked.
    pub fn resolve(&self, index: usize) -> Result<Vec<usize>, String> {
        let sources = &self.layers;
        if sources.is_empty() || sources.len() > MAX_ROUTE_SOURCES {
            return Err(format!(
                "a route takes 1 to {MAX_ROUTE_SOURCES} layers, got {}",
                sources.len()
            ));
        }
        let mut resolved = Vec::with_capacity(sources.len());
        for &s in sources {
            let abs = if s < 0 { index as isize + s } else { s };
            if abs < 0 || abs as usize >= index {
                return Err(format!("route source {s} is not an earlier layer"));
            }
            if resolved.contains(&(abs as usize)) {
                return Err(format!("route source {s} is given twice"));
            }
            resolved.push(abs as usize);
        }
        Ok(resolved)
    }
}

/// A route over earlier layers, by absolute index.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Route {
    /// The layers whose outputs are concatenated, in order.
    pub sources: Vec<usize>,
}

impl Route {
    /// A route over the given layers.
    pub fn new(sources: Vec<usize>) -> Self {
        Self { sources }
    }

    /// The output shape for the sources' shapes.
    pub fn output_shape(&self, inputs: &[Shape]) -> Result<Shape, ShapeError> {
        let Some(&first) = inputs.first() else {
            return Err(shape_error("route", "at least one source", [0; 4]));
        };
        let mut channels = 0;
        for &s in inputs {
            if s[0] != first[0] || s[2] != first[2] || s[3] != first[3] {
                let expected = format!(
                    "[{}, c, {}, {}] like its first source",
                    first[0], first[2], first[3]
                );
                let all: Vec<String> = inputs.iter().map(|&s| shape_string(s)).collect();
                return Err(ShapeError {
                    what: format!(
                        "route over layers {:?} (sources {})",
                        self.sources,
                        all.join(", ")
                    ),
                    expected,
                    got: shape_string(s),
                });
            }
            channels += s[1];
        }
        Ok([first[0], channels, first[2], first[3]])
    }

    /// Concatenates the sources into `y`.
    pub fn forward(&self, inputs: &[&Tensor], y: &mut Tensor) -> Result<(), ShapeError> {
        if inputs.len() > MAX_ROUTE_SOURCES {
            let expected = format!("at most {MAX_ROUTE_SOURCES} sources");
            return Err(shape_error("route", expected, [inputs.len(), 0, 0, 0]));
        }
        let mut shapes = [[0; 4]; MAX_ROUTE_SOURCES];
        let mut slices: [&[f32]; MAX_ROUTE_SOURCES] = [&[]; MAX_ROUTE_SOURCES];
        for ((shape, slice), t) in shapes.iter_mut().zip(&mut slices).zip(inputs) {
            *shape = t.shape();
            *slice = t.data();
        }
        y.resize(self.output_shape(&shapes[..inputs.len()])?);
        anchordist_kernels::concat::forward(&slices[..inputs.len()], y.n(), y.data_mut());
        Ok(())
    }

    /// Adds each source's share of `dy` into its gradient; `dxs` in the order of `sources`.
    pub fn backward(&self, dy: &Tensor, dxs: &mut [&mut Tensor]) -> Result<(), ShapeError> {
        let shapes: Vec<Shape> = dxs.iter().map(|t| t.shape()).collect();
        expect_same(
            "route output gradient",
            self.output_shape(&shapes)?,
            dy.shape(),
        )?;
        let mut slices: Vec<&mut [f32]> = dxs.iter_mut().map(|t| t.data_mut()).collect();
        anchordist_kernels::concat::backward(dy.data(), dy.n(), &mut slices);
        Ok(())
    }
}

impl LayerKind for RouteSpec {
    type Layer = Route;

    const NAMES: &'static [&'static str] = &["route"];

    fn read_cfg(s: &Section, context: &mut CfgContext<'_>) -> Result<Self, ConfigError> {
        check_keys(s, &["layers"])?;
        let (index, layers) = (context.earlier.index(), context.earlier.outputs);
        let expected = format!(
            "1 to {MAX_ROUTE_SOURCES} distinct earlier layers, comma-separated: negative counts \
             back from this layer ({index}), others are absolute"
        );
        let e = s
            .get("layers")
            .ok_or_else(|| missing(s, "layers", &expected))?;
        if e.value.split(',').count() > MAX_ROUTE_SOURCES {
            return Err(bad(s, e, expected));
        }
        let sources = e
            .value
            .split(',')
            .map(|t| t.trim().parse::<isize>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|_| bad(s, e, &expected))?;
        let spec = Self { layers: sources };
        let resolved = spec.resolve(index).map_err(|_| bad(s, e, &expected))?;
        let stride = layers[resolved[0]].stride;
        if let Some(&other) = resolved.iter().find(|&&r| layers[r].stride != stride) {
            return Err(bad(
                s,
                e,
                format!(
                    "layers of one resolution; layer {} has stride {stride} and layer {other} \
                     stride {}",
                    resolved[0], layers[other].stride
                ),
            ));
        }
        Ok(spec)
    }

    fn write_cfg(&self, s: &mut Section) {
        let list: Vec<String> = self.layers.iter().map(|l| l.to_string()).collect();
        s.push("layers", list.join(","));
    }

    /// The sources' channels together, at the first source's stride.
    fn output_features(&self, earlier: Earlier<'_, Features>) -> Result<Features, String> {
        let sources = self.resolve(earlier.index())?;
        Ok(Features {
            channels: sources.iter().fold(0usize, |sum, &s| {
                sum.saturating_add(earlier.outputs[s].channels)
            }),
            stride: earlier.outputs[sources[0]].stride,
        })
    }

    /// Sources compared as absolute indices, so that `layers=-9` and `layers=16` agree.
    fn same_topology(&self, other: &Self, index: usize, _: bool) -> bool {
        self.absolute(index) == other.absolute(index)
    }

    fn build(&self, context: BuildContext<'_>) -> Result<Route, String> {
        Ok(Route::new(self.resolve(context.index)?))
    }
}

impl LayerOps for Route {
    fn describe(&self) -> String {
        format!("route {:?}", self.sources)
    }

    fn sources(&self) -> &[usize] {
        &self.sources
    }

    fn output_shape_for(&self, inputs: Earlier<'_, Shape>) -> Result<Shape, ShapeError> {
        let sources: Vec<Shape> = self.sources.iter().map(|&s| inputs.outputs[s]).collect();
        self.output_shape(&sources)
    }

    fn run_forward(&mut self, pass: Forward<'_>) -> Result<(), ShapeError> {
        let mut sources: [&Tensor; MAX_ROUTE_SOURCES] = [pass.inputs.input; MAX_ROUTE_SOURCES];
        for (slot, &s) in sources.iter_mut().zip(&self.sources) {
            *slot = &pass.inputs.outputs[s];
        }
        self.forward(&sources[..self.sources.len()], pass.output)
    }

    fn run_backward(&mut self, pass: Backward<'_>) -> Result<(), ShapeError> {
        let mut slots: Vec<Option<&mut Tensor>> = (0..self.sources.len()).map(|_| None).collect();
        for (j, g) in pass.earlier_grads.iter_mut().enumerate() {
            if let Some(pos) = self.sources.iter().position(|&s| s == j) {
                slots[pos] = Some(g);
            }
        }
        let mut dxs: Vec<&mut Tensor> = slots.into_iter().flatten().collect();
        self.backward(pass.output_grad, &mut dxs)
    }

    /// `Concat` along channels, `Identity` for one source.
    fn export_onnx(&self, onnx: OnnxContext<'_>) -> Result<(), String> {
        let sources: Vec<&str> = self
            .sources
            .iter()
            .map(|&s| onnx.values.outputs[s].as_str())
            .collect();
        let node = match sources.len() {
            1 => Node::new("Identity", onnx.name, &sources, &[onnx.output]),
            _ => Node::new("Concat", onnx.name, &sources, &[onnx.output])
                .with(Attribute::int("axis", 1)),
        };
        onnx.graph.nodes.push(node);
        Ok(())
    }
}
