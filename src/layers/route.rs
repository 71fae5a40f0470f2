//! Darknet's route: the outputs of earlier layers concatenated along channels.
//! Shapes: `[n, c_i, h, w]` for each source -> `[n, sum c_i, h, w]`.

use super::{expect_same, shape_error};
use crate::tensor::{shape_string, Shape, ShapeError, Tensor};

/// The most layers one route may concatenate (Darknet's own configs use at most four); a
/// fixed bound lets the forward gather its sources without allocating.
pub const MAX_ROUTE_SOURCES: usize = 8;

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
        kernels::concat::forward(&slices[..inputs.len()], y.n(), y.data_mut());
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
        kernels::concat::backward(dy.data(), dy.n(), &mut slices);
        Ok(())
    }
}
