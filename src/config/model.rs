//! A model configuration read from and written to cfg text: the input size, the network's
//! layers ([`NetworkSpec`]) and, for the anchor-distance detector, its head
//! ([`HeadConfig`]). The keys each section takes, the decisions about Darknet's own keys and
//! the naming of layers are documented in [`crate::config`].

use super::cfg::{self, Section};
use super::error::ConfigError;
use super::head::{head_section, read_head, HEAD_SECTION};
use super::layers::{layer_names, same_layers, LayerReader};
use super::values::{bad, check_keys, integer, structure};
use crate::layers::{Activation, ConvSpec};
use crate::network::{DetectorShape, LayerSpec, NamedLayer, NetworkSpec};

pub use super::head::{
    Assignment, Box3d, DistancePrior, HeadConfig, MAX_CLASSES, MAX_CLASS_NAME, MAX_MEAN_DIMENSION,
    MAX_PREDICTORS, MAX_REFERENCE_FOCAL,
};
pub use super::layers::{MAX_LAYERS, MAX_LAYER_CHANNELS};
pub use super::values::{MAX_FILTERS, MAX_KERNEL, MAX_PARAMETERS, MAX_STRIDE};

/// Largest input width or height.
pub const MAX_SIDE: usize = 8192;
/// Most input channels.
pub const MAX_INPUT_CHANNELS: usize = 64;
/// The detector's output stride: its input sides must be multiples of it.
pub const DETECTOR_STRIDE: usize = 32;

/// Darknet's `[net]` keys for training and augmentation (those of pjreddie/darknet's
/// `parse_net_options`). This engine takes its training options from the command line, so
/// these are accepted, kept verbatim and written back, but not interpreted.
pub const DARKNET_NET_KEYS: &[&str] = &[
    "batch",
    "subdivisions",
    "learning_rate",
    "momentum",
    "decay",
    "time_steps",
    "notruth",
    "random",
    "adam",
    "B1",
    "B2",
    "eps",
    "inputs",
    "max_crop",
    "min_crop",
    "max_ratio",
    "min_ratio",
    "center",
    "clip",
    "angle",
    "aspect",
    "saturation",
    "exposure",
    "hue",
    "policy",
    "burn_in",
    "power",
    "step",
    "scale",
    "steps",
    "scales",
    "gamma",
    "max_batches",
];

/// Darknet's output sections that hold its own loss settings: recognised, kept verbatim and
/// written back, not interpreted (this engine's head is `[anchor_distance]`).
pub const DARKNET_OUTPUT_SECTIONS: &[&str] = &["region", "cost"];

/// A Darknet section kept verbatim (`[region]`, `[cost]`): its name and entries in order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DarknetSection {
    /// The section's name.
    pub name: String,
    /// `(key, value)` pairs, in order.
    pub options: Vec<(String, String)>,
}

/// A model: input size, layers and, for a detector, its head.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelConfig {
    /// Input width in pixels.
    pub width: usize,
    /// Input height in pixels.
    pub height: usize,
    /// Input channels (equal to `network.input_channels`).
    pub channels: usize,
    /// The layers, named as [`crate::config`] describes.
    pub network: NetworkSpec,
    /// The `[anchor_distance]` head; `None` for a plain network (a Darknet classifier, or
    /// YOLOv2 whose `[region]` is kept in `darknet_output`).
    pub head: Option<HeadConfig>,
    /// Darknet's training keys of `[net]` ([`DARKNET_NET_KEYS`]), verbatim, in order.
    pub darknet_net_options: Vec<(String, String)>,
    /// Darknet's output sections ([`DARKNET_OUTPUT_SECTIONS`]) after the last layer,
    /// verbatim, in order.
    pub darknet_output: Vec<DarknetSection>,
}

/// Darknet's aliases of the sections this engine reads, canonical name first.
const NET_NAMES: &[&str] = &["net", "network"];
fn section_list() -> String {
    let mut names: Vec<&str> = vec![NET_NAMES[0]];
    names.extend(LayerSpec::SECTIONS.iter().map(|names| names[0]));
    names.extend(DARKNET_OUTPUT_SECTIONS);
    names.push(HEAD_SECTION);
    names
        .iter()
        .map(|n| format!("[{n}]"))
        .collect::<Vec<_>>()
        .join(", ")
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Refuses a network whose inference at the `[net]` section's input would need more than
/// [`crate::network::MAX_INFERENCE_BYTES`]. An input that does not fit the layers is left to
/// [`crate::network::Network::output_shapes`], which names the layer.
fn check_inference_memory(
    net: &Section,
    network: &NetworkSpec,
    input: [usize; 4],
) -> Result<(), ConfigError> {
    let Some(excess) = network
        .inference_memory(input)
        .ok()
        .and_then(|m| m.excess())
    else {
        return Ok(());
    };
    let [_, _, height, width] = input;
    Err(structure(
        net,
        format!("width={width}, height={height}: {excess}; lower width and height"),
    ))
}

impl ModelConfig {
    /// The network input of one image at the model's size: `[1, channels, height, width]`,
    /// the shape a detection runs at and its memory is reckoned for.
    pub fn input_shape(&self) -> [usize; 4] {
        [1, self.channels, self.height, self.width]
    }

    /// Reads a configuration from cfg text; see [`crate::config`] for the sections and keys.
    pub fn from_cfg(text: &str) -> Result<Self, ConfigError> {
        Self::from_sections(&cfg::parse(text)?)
    }

    /// Reads a configuration from cfg bytes (checked for size and UTF-8 first).
    pub fn from_cfg_bytes(bytes: &[u8]) -> Result<Self, ConfigError> {
        Self::from_sections(&cfg::parse_bytes(bytes)?)
    }

    /// Interprets parsed sections: `[net]` first, the layers, then either Darknet's output
    /// sections or `[anchor_distance]`, which must be last.
    pub fn from_sections(sections: &[Section]) -> Result<Self, ConfigError> {
        let Some(net) = sections.first() else {
            return Err(ConfigError::Structure {
                line: 1,
                section: NET_NAMES[0].into(),
                problem: "the text has no sections; a model configuration starts with [net]".into(),
            });
        };
        if !NET_NAMES.contains(&net.name.as_str()) {
            return Err(structure(
                net,
                "the first section must be [net] (width, height, channels)",
            ));
        }
        let mut net_keys = vec!["width", "height", "channels"];
        net_keys.extend(DARKNET_NET_KEYS);
        check_keys(net, &net_keys)?;
        let width = integer(net, "width", 1, MAX_SIDE, None)?;
        let height = integer(net, "height", 1, MAX_SIDE, None)?;
        let channels = integer(net, "channels", 1, MAX_INPUT_CHANNELS, None)?;
        let darknet_net_options = net
            .entries
            .iter()
            .filter(|e| DARKNET_NET_KEYS.contains(&e.key.as_str()))
            .map(|e| (e.key.clone(), e.value.clone()))
            .collect();

        let mut reader = LayerReader::new(channels);
        let mut head: Option<(HeadConfig, &Section)> = None;
        let mut darknet_output: Vec<DarknetSection> = Vec::new();
        let mut first_output: Option<&Section> = None;
        for s in &sections[1..] {
            if let Some((_, h)) = &head {
                return Err(structure(
                    s,
                    format!(
                        "[{HEAD_SECTION}] (line {}) must be the last section; move [{}] before it",
                        h.line, s.name
                    ),
                ));
            }
            let name = s.name.as_str();
            if DARKNET_OUTPUT_SECTIONS.contains(&name) {
                first_output.get_or_insert(s);
                darknet_output.push(DarknetSection {
                    name: s.name.clone(),
                    options: s
                        .entries
                        .iter()
                        .map(|e| (e.key.clone(), e.value.clone()))
                        .collect(),
                });
            } else if name == HEAD_SECTION {
                if let Some(o) = first_output {
                    return Err(structure(
                        s,
                        format!(
                            "a model has either Darknet's [{}] (line {}) or [{HEAD_SECTION}], \
                             not both",
                            o.name, o.line
                        ),
                    ));
                }
                head = Some((read_head(s)?, s));
            } else if NET_NAMES.contains(&name) {
                return Err(structure(
                    s,
                    format!("[net] is given twice (first on line {})", net.line),
                ));
            } else if let Some(read) = LayerSpec::cfg_reader(name) {
                if let Some(o) = first_output {
                    return Err(structure(
                        s,
                        format!(
                            "a layer after Darknet's [{}] (line {}); its output sections must \
                             follow every layer",
                            o.name, o.line
                        ),
                    ));
                }
                reader.read(s, read)?;
            } else {
                return Err(ConfigError::UnknownSection {
                    line: s.line,
                    section: s.name.clone(),
                    expected: section_list(),
                });
            }
        }
        if reader.specs.is_empty() {
            return Err(structure(
                net,
                "the network has no layers: add [convolutional] and other layer sections after [net]",
            ));
        }

        let mut multiple = 1;
        for (features, &section) in reader.features.iter().zip(&reader.sections) {
            multiple = multiple / gcd(multiple, features.stride) * features.stride;
            if multiple > MAX_SIDE {
                return Err(structure(
                    section,
                    format!(
                        "the layers' strides need input sides that are multiples of {multiple}, \
                         more than the largest input side ({MAX_SIDE})"
                    ),
                ));
            }
        }
        if let Some((h, hs)) = &head {
            check_head_fits(h, hs, &reader)?;
            multiple = multiple / gcd(multiple, DETECTOR_STRIDE) * DETECTOR_STRIDE;
        }
        for (key, side) in [("width", width), ("height", height)] {
            if !side.is_multiple_of(multiple) {
                let e = net.get(key).expect("width and height were read above");
                return Err(bad(
                    net,
                    e,
                    format!(
                        "a multiple of {multiple} (the network's total stride{})",
                        if head.is_some() {
                            ", at least the detector's 32"
                        } else {
                            ""
                        }
                    ),
                ));
            }
        }

        let names = layer_names(&reader.specs);
        let layers = reader
            .specs
            .into_iter()
            .zip(names)
            .map(|(spec, name)| NamedLayer { name, spec })
            .collect();
        let network = NetworkSpec {
            input_channels: channels,
            input_multiple: multiple,
            layers,
        };
        check_inference_memory(net, &network, [1, channels, height, width])?;
        Ok(Self {
            width,
            height,
            channels,
            network,
            head: head.map(|(h, _)| h),
            darknet_net_options,
            darknet_output,
        })
    }

    /// The canonical cfg text: `[net]`, one section per layer (each after a `# layer i:
    /// name` comment), Darknet's output sections, `[anchor_distance]`. Every key is written,
    /// defaults included, so the text says everything the model is.
    /// [`ModelConfig::from_cfg`] reads it back to an equal configuration, and writing that
    /// gives the same text.
    pub fn to_cfg(&self) -> String {
        let mut out = String::new();
        let mut net = Section::new(NET_NAMES[0]);
        net.push("width", self.width);
        net.push("height", self.height);
        net.push("channels", self.channels);
        for (k, v) in &self.darknet_net_options {
            net.push(k, v);
        }
        cfg::write_section(&mut out, &net, None);
        for (i, layer) in self.network.layers.iter().enumerate() {
            let comment = format!("layer {i}: {}", layer.name);
            cfg::write_section(&mut out, &layer.spec.to_section(), Some(&comment));
        }
        for d in &self.darknet_output {
            let mut s = Section::new(&d.name);
            for (k, v) in &d.options {
                s.push(k, v);
            }
            cfg::write_section(&mut out, &s, None);
        }
        if let Some(h) = &self.head {
            cfg::write_section(&mut out, &head_section(h), None);
        }
        out
    }

    /// The detector of `shape` ([`NetworkSpec::detector`]) with an RGB input of `width` x
    /// `height` and `head`, checked by [`ModelConfig::validate`].
    pub fn detector(
        shape: &DetectorShape,
        width: usize,
        height: usize,
        head: HeadConfig,
    ) -> Result<Self, ConfigError> {
        let config = Self {
            width,
            height,
            channels: 3,
            network: NetworkSpec::detector(shape),
            head: Some(head),
            darknet_net_options: Vec::new(),
            darknet_output: Vec::new(),
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks that the configuration is one a cfg can hold, by writing it and reading it
    /// back: errors name lines of [`ModelConfig::to_cfg`]'s text; a configuration that reads
    /// back different (layer names or input multiple other than the cfg implies, values
    /// that do not survive the text) is a [`ConfigError::Structure`] on line 0.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let back = Self::from_cfg(&self.to_cfg())?;
        if back == *self {
            return Ok(());
        }
        let problem = if let Some((i, (a, b))) = self
            .network
            .layers
            .iter()
            .zip(&back.network.layers)
            .enumerate()
            .find(|(_, (a, b))| a != b)
        {
            format!(
                "layer {i} is {a:?} but its cfg reads back as {b:?} (names follow the \
                 topology: see anchordist::config)"
            )
        } else if back.network.input_multiple != self.network.input_multiple {
            format!(
                "input_multiple is {} but the layers imply {}",
                self.network.input_multiple, back.network.input_multiple
            )
        } else {
            "the configuration does not read back equal from its cfg text (channels must \
             equal network.input_channels; values must be one-line, trimmed names)"
                .into()
        };
        Err(ConfigError::Structure {
            line: 0,
            section: NET_NAMES[0].into(),
            problem,
        })
    }

    /// The [`DetectorShape`] this configuration is, if its network is exactly
    /// [`NetworkSpec::detector`] of that shape (width multiplier taken from the first
    /// convolution's filters over 32) with an RGB input and a head.
    pub fn detector_shape(&self) -> Option<DetectorShape> {
        let head = self.head.as_ref()?;
        let &LayerSpec::Conv(ConvSpec { filters, .. }) = &self.network.layers.first()?.spec else {
            return None;
        };
        let specs: Vec<LayerSpec> = self.network.layers.iter().map(|l| l.spec.clone()).collect();
        [false, true].into_iter().find_map(|passthrough| {
            let shape = DetectorShape {
                width_multiplier: filters as f32 / 32.0,
                predictors: head.predictors(),
                classes: head.score_channels(),
                passthrough,
                distance_uncertainty: head.distance_uncertainty,
                box_3d: head.box_3d.is_some(),
            };
            let template: Vec<LayerSpec> = NetworkSpec::detector(&shape)
                .layers
                .into_iter()
                .map(|l| l.spec)
                .collect();
            (self.channels == 3 && same_layers(&template, &specs, true)).then_some(shape)
        })
    }
}

/// Checks that the network ends the way the head needs: a linear convolution with
/// [`HeadConfig::output_channels`] filters.
fn check_head_fits(h: &HeadConfig, hs: &Section, layers: &LayerReader) -> Result<(), ConfigError> {
    let last = layers.sections.last().expect("checked non-empty");
    let spec = layers.specs.last().expect("checked non-empty");
    let &LayerSpec::Conv(ConvSpec {
        filters,
        activation: Activation::Linear,
        ..
    }) = spec
    else {
        return Err(structure(
            last,
            format!(
                "the last layer before [{HEAD_SECTION}] must be a [convolutional] with \
                 activation=linear, whose raw outputs the head decodes"
            ),
        ));
    };
    if filters != h.output_channels() {
        let e = last.get("filters").expect("a conv has filters");
        return Err(bad(
            last,
            e,
            format!(
                "k (4 + 1 + 1 + C{}{}) = {} x {} = {} filters, for k = {} and C = {} class \
                 scores{}{} ([{HEAD_SECTION}] on line {})",
                if h.distance_uncertainty { " + 1" } else { "" },
                if h.box_3d.is_some() { " + 5" } else { "" },
                h.predictors(),
                h.output_channels() / h.predictors(),
                h.output_channels(),
                h.predictors(),
                h.score_channels(),
                if h.distance_uncertainty {
                    " and a distance log-variance"
                } else {
                    ""
                },
                if h.box_3d.is_some() {
                    " and 3D dimensions and orientation"
                } else {
                    ""
                },
                hs.line
            ),
        ));
    }
    Ok(())
}

/// The canonical cfg text of the detector of `shape` with an RGB input of `width` x `height`
/// and `head` (what `configs/` holds); [`ModelConfig::from_cfg`] reads it back exactly.
pub fn detector_cfg(
    shape: &DetectorShape,
    width: usize,
    height: usize,
    head: &HeadConfig,
) -> Result<String, ConfigError> {
    Ok(ModelConfig::detector(shape, width, height, head.clone())?.to_cfg())
}
