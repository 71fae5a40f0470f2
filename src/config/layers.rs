//! The layer sections of a cfg: read in order, each by its kind's reader
//! ([`crate::layers::LayerKind::read_cfg`]) with what it needs of the layers before, checked
//! against the network's limits, and named by their topology.

use super::cfg::Section;
use super::error::ConfigError;
use super::model::MAX_SIDE;
use super::values::structure;
use crate::layers::{CfgContext, CfgReader, Earlier, Features};
use crate::network::{DetectorShape, LayerSpec, NetworkSpec};

/// Most layers in a network.
pub const MAX_LAYERS: usize = 1024;
/// Most channels of any layer's output (routes and reorgs multiply them).
pub const MAX_LAYER_CHANNELS: usize = 1 << 20;

/// The layers read so far, with what the next layer's checks need.
pub(super) struct LayerReader<'a> {
    /// The network input's features.
    input: Features,
    /// Each layer's specification.
    pub(super) specs: Vec<LayerSpec>,
    /// Each layer's section.
    pub(super) sections: Vec<&'a Section>,
    /// Each layer's output features.
    pub(super) features: Vec<Features>,
    /// The convolution weights so far.
    weights: u64,
}

impl<'a> LayerReader<'a> {
    /// No layers yet, over an input of `channels`.
    pub(super) fn new(channels: usize) -> Self {
        Self {
            input: Features {
                channels,
                stride: 1,
            },
            specs: Vec::new(),
            sections: Vec::new(),
            features: Vec::new(),
            weights: 0,
        }
    }

    /// Reads one layer section with its kind's `read` and appends it.
    pub(super) fn read(&mut self, s: &'a Section, read: CfgReader) -> Result<(), ConfigError> {
        if self.specs.len() == MAX_LAYERS {
            return Err(structure(s, format!("more than {MAX_LAYERS} layers")));
        }
        let earlier = Earlier::new(&self.input, &self.features);
        let mut context = CfgContext {
            earlier,
            weights: &mut self.weights,
        };
        let spec = read(s, &mut context)?;
        let Features { channels, stride } = spec
            .output_features(earlier)
            .map_err(|problem| structure(s, problem))?;
        if channels > MAX_LAYER_CHANNELS {
            return Err(structure(
                s,
                format!("{channels} output channels, more than the {MAX_LAYER_CHANNELS} allowed"),
            ));
        }
        if stride > MAX_SIDE {
            return Err(structure(
                s,
                format!(
                    "the network downsamples by {stride} here, more than the largest input \
                     side ({MAX_SIDE}) allows"
                ),
            ));
        }
        self.specs.push(spec);
        self.sections.push(s);
        self.features.push(Features { channels, stride });
        Ok(())
    }
}

/// Whether two layer lists have the same topology ([`LayerSpec::same_topology`] layer by
/// layer), comparing output widths only when `widths` is set.
pub(super) fn same_layers(a: &[LayerSpec], b: &[LayerSpec], widths: bool) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .enumerate()
            .all(|(i, (x, y))| x.same_topology(y, i, widths))
}

/// The names of a cfg's layers: those of [`NetworkSpec::detector`] (with or without
/// passthrough) or of [`NetworkSpec::darknet19_classifier`] when the topology is theirs
/// (whatever the widths), else `layers.{i}` by position.
pub(super) fn layer_names(specs: &[LayerSpec]) -> Vec<String> {
    let detector = |passthrough| {
        NetworkSpec::detector(&DetectorShape {
            width_multiplier: 1.0,
            predictors: 1,
            classes: 0,
            passthrough,
            distance_uncertainty: false,
            box_3d: false,
        })
    };
    let templates = [
        detector(false),
        detector(true),
        NetworkSpec::darknet19_classifier(1, 1.0),
    ];
    for t in templates {
        let template: Vec<LayerSpec> = t.layers.iter().map(|l| l.spec.clone()).collect();
        if same_layers(&template, specs, false) {
            return t.layers.into_iter().map(|l| l.name).collect();
        }
    }
    (0..specs.len()).map(|i| format!("layers.{i}")).collect()
}
