//! A model configuration read from and written to cfg text: the input size, the network's
//! layers ([`NetworkSpec`]) and, for the anchor-distance detector, its head
//! ([`HeadConfig`]). The keys each section takes, the decisions about Darknet's own keys and
//! the naming of layers are documented in [`crate::config`].

use super::cfg::{self, Section};
use super::error::ConfigError;
use super::head::{head_section, read_head, HEAD_SECTION};
use super::values::{bad, check_keys, choice, flag, integer, missing, structure, ungrouped};
use crate::layers::reorg::ReorgKind;
use crate::layers::Activation;
use crate::network::{DetectorShape, LayerSpec, NamedLayer, NetworkSpec, MAX_ROUTE_SOURCES};

pub use super::head::{
    Assignment, Box3d, DistancePrior, HeadConfig, MAX_CLASSES, MAX_CLASS_NAME, MAX_MEAN_DIMENSION,
    MAX_PREDICTORS, MAX_REFERENCE_FOCAL,
};
pub use super::values::{MAX_FILTERS, MAX_KERNEL, MAX_PARAMETERS, MAX_STRIDE};

/// Largest input width or height.
pub const MAX_SIDE: usize = 8192;
/// Most input channels.
pub const MAX_INPUT_CHANNELS: usize = 64;
/// Most layers in a network.
pub const MAX_LAYERS: usize = 1024;
/// Most channels of any layer's output (routes and reorgs multiply them).
pub const MAX_LAYER_CHANNELS: usize = 1 << 20;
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
const LAYER_SECTIONS: &[(&str, &[&str])] = &[
    ("convolutional", &["convolutional", "conv"]),
    ("maxpool", &["maxpool", "max"]),
    ("route", &["route"]),
    ("reorg", &["reorg"]),
    ("avgpool", &["avgpool", "avg"]),
    ("softmax", &["softmax", "soft"]),
];

const CONV_KEYS: &[&str] = &[
    "filters",
    "size",
    "stride",
    "pad",
    "padding",
    "batch_normalize",
    "activation",
    "groups",
];

fn section_list() -> String {
    let mut names: Vec<&str> = vec![NET_NAMES[0]];
    names.extend(LAYER_SECTIONS.iter().map(|(n, _)| *n));
    names.extend(DARKNET_OUTPUT_SECTIONS);
    names.push(HEAD_SECTION);
    names
        .iter()
        .map(|n| format!("[{n}]"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What the parser knows about each layer while reading: its section, output channels and
/// cumulative stride.
struct LayerInfo<'a> {
    section: &'a Section,
    channels: usize,
    stride: usize,
}

/// The layers read so far, with what the next layer's checks need.
struct LayerReader<'a> {
    input_channels: usize,
    specs: Vec<LayerSpec>,
    infos: Vec<LayerInfo<'a>>,
    parameters: u64,
}

impl<'a> LayerReader<'a> {
    fn input(&self) -> (usize, usize) {
        self.infos
            .last()
            .map_or((self.input_channels, 1), |l| (l.channels, l.stride))
    }

    /// Reads one layer section (`canonical` is its canonical name) and appends it.
    fn read(&mut self, s: &'a Section, canonical: &str) -> Result<(), ConfigError> {
        if self.specs.len() == MAX_LAYERS {
            return Err(structure(s, format!("more than {MAX_LAYERS} layers")));
        }
        let (in_channels, in_stride) = self.input();
        let (spec, channels, stride) = match canonical {
            "convolutional" => self.conv(s, in_channels, in_stride)?,
            "maxpool" => {
                check_keys(s, &["size", "stride"])?;
                // Darknet's defaults: stride 1, size = stride.
                let stride = integer(s, "stride", 1, MAX_STRIDE, Some(1))?;
                let size = integer(s, "size", 1, MAX_KERNEL, Some(stride))?;
                let spec = LayerSpec::MaxPool { size, stride };
                (spec, in_channels, in_stride * stride)
            }
            "route" => self.route(s)?,
            "reorg" => {
                check_keys(s, &["stride", "kind"])?;
                let stride = integer(s, "stride", 1, MAX_STRIDE, Some(1))?;
                let kinds = [
                    ("darknet", ReorgKind::Darknet),
                    ("space_to_depth", ReorgKind::SpaceToDepth),
                ];
                let kind = choice(s, "kind", &kinds, Some(ReorgKind::Darknet))?;
                if kind == ReorgKind::Darknet && !in_channels.is_multiple_of(stride * stride) {
                    return Err(structure(
                        s,
                        format!(
                            "Darknet's reorg /{stride} needs input channels that are a multiple \
                             of {}, got {in_channels}; use kind=space_to_depth or change the \
                             filters before it",
                            stride * stride
                        ),
                    ));
                }
                let spec = LayerSpec::Reorg { stride, kind };
                (spec, in_channels * stride * stride, in_stride * stride)
            }
            "avgpool" => {
                check_keys(s, &[])?;
                (LayerSpec::GlobalAvgPool, in_channels, in_stride)
            }
            _ => {
                check_keys(s, &["groups"])?;
                ungrouped(s)?;
                (LayerSpec::Softmax, in_channels, in_stride)
            }
        };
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
        self.infos.push(LayerInfo {
            section: s,
            channels,
            stride,
        });
        Ok(())
    }

    fn conv(
        &mut self,
        s: &Section,
        in_channels: usize,
        in_stride: usize,
    ) -> Result<(LayerSpec, usize, usize), ConfigError> {
        check_keys(s, CONV_KEYS)?;
        let filters = integer(s, "filters", 1, MAX_FILTERS, None)?;
        let size = integer(s, "size", 1, MAX_KERNEL, Some(1))?;
        let stride = integer(s, "stride", 1, MAX_STRIDE, Some(1))?;
        ungrouped(s)?;
        let pad = match (s.get("pad"), s.get("padding")) {
            (Some(_), Some(e)) => {
                return Err(bad(
                    s,
                    e,
                    "either pad=1 (Darknet's size/2) or padding=N, not both",
                ))
            }
            // Darknet's pad is a flag: 1 means size / 2, whatever the size.
            (Some(_), None) => {
                if flag(s, "pad")? {
                    size / 2
                } else {
                    0
                }
            }
            (None, _) => integer(s, "padding", 0, size, Some(0))?,
        };
        let batch_norm = flag(s, "batch_normalize")?;
        let activations = [("leaky", Activation::Leaky), ("linear", Activation::Linear)];
        // Darknet's default activation, logistic, is not one this engine has: so no default.
        let activation = choice(s, "activation", &activations, None)?;
        let weights = (filters as u64) * (in_channels as u64) * (size * size) as u64;
        self.parameters += weights;
        if self.parameters > MAX_PARAMETERS {
            let e = s.get("filters").expect("filters was read above");
            return Err(bad(
                s,
                e,
                format!(
                    "a network of at most {MAX_PARAMETERS} weights; this layer brings it to {}",
                    self.parameters
                ),
            ));
        }
        let spec = LayerSpec::Conv {
            filters,
            size,
            stride,
            pad,
            batch_norm,
            activation,
        };
        Ok((spec, filters, in_stride * stride))
    }

    fn route(&self, s: &Section) -> Result<(LayerSpec, usize, usize), ConfigError> {
        check_keys(s, &["layers"])?;
        let index = self.specs.len();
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
        let mut sources = Vec::new();
        let mut resolved: Vec<usize> = Vec::new();
        for t in e.value.split(',') {
            let v: isize = t.trim().parse().map_err(|_| bad(s, e, &expected))?;
            let abs = if v < 0 { index as isize + v } else { v };
            if abs < 0 || abs as usize >= index || resolved.contains(&(abs as usize)) {
                return Err(bad(s, e, expected));
            }
            sources.push(v);
            resolved.push(abs as usize);
        }
        let stride = self.infos[resolved[0]].stride;
        if let Some(&other) = resolved.iter().find(|&&r| self.infos[r].stride != stride) {
            return Err(bad(
                s,
                e,
                format!(
                    "layers of one resolution; layer {} has stride {stride} and layer {other} \
                     stride {}",
                    resolved[0], self.infos[other].stride
                ),
            ));
        }
        let channels = resolved.iter().map(|&r| self.infos[r].channels).sum();
        Ok((LayerSpec::Route { layers: sources }, channels, stride))
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

/// Whether two layer lists have the same topology: the same kinds, kernels, strides,
/// paddings, batch norms, activations, reorgs and route sources (resolved to absolute
/// indices), comparing convolutions' filters only when `filters` is set.
fn same_layers(a: &[LayerSpec], b: &[LayerSpec], filters: bool) -> bool {
    let absolute = |i: usize, sources: &[isize]| -> Vec<isize> {
        sources
            .iter()
            .map(|&s| if s < 0 { i as isize + s } else { s })
            .collect()
    };
    a.len() == b.len()
        && a.iter().zip(b).enumerate().all(|(i, pair)| match pair {
            (LayerSpec::Route { layers: x }, LayerSpec::Route { layers: y }) => {
                absolute(i, x) == absolute(i, y)
            }
            (
                &LayerSpec::Conv {
                    filters: fa,
                    size: sa,
                    stride: ta,
                    pad: pa,
                    batch_norm: ba,
                    activation: aa,
                },
                &LayerSpec::Conv {
                    filters: fb,
                    size: sb,
                    stride: tb,
                    pad: pb,
                    batch_norm: bb,
                    activation: ab,
                },
            ) => (!filters || fa == fb) && (sa, ta, pa, ba, aa) == (sb, tb, pb, bb, ab),
            (x, y) => x == y,
        })
}

/// The names of a cfg's layers: those of [`NetworkSpec::detector`] (with or without
/// passthrough) or of [`NetworkSpec::darknet19_classifier`] when the topology is theirs
/// (whatever the widths), else `layers.{i}` by position.
fn layer_names(specs: &[LayerSpec]) -> Vec<String> {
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

        let mut reader = LayerReader {
            input_channels: channels,
            specs: Vec::new(),
            infos: Vec::new(),
            parameters: 0,
        };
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
            } else if let Some((canonical, _)) = LAYER_SECTIONS
                .iter()
                .find(|(_, names)| names.contains(&name))
            {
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
                reader.read(s, canonical)?;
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
        for info in &reader.infos {
            multiple = multiple / gcd(multiple, info.stride) * info.stride;
            if multiple > MAX_SIDE {
                return Err(structure(
                    info.section,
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
            cfg::write_section(&mut out, &layer_section(&layer.spec), Some(&comment));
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
        let &LayerSpec::Conv { filters, .. } = &self.network.layers.first()?.spec else {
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
    let last = layers.infos.last().expect("checked non-empty").section;
    let spec = layers.specs.last().expect("checked non-empty");
    let &LayerSpec::Conv {
        filters,
        activation: Activation::Linear,
        ..
    } = spec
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

fn layer_section(spec: &LayerSpec) -> Section {
    match spec {
        &LayerSpec::Conv {
            filters,
            size,
            stride,
            pad,
            batch_norm,
            activation,
        } => {
            let mut s = Section::new("convolutional");
            s.push("filters", filters);
            s.push("size", size);
            s.push("stride", stride);
            if pad == size / 2 {
                s.push("pad", 1);
            } else {
                s.push("padding", pad);
            }
            s.push("batch_normalize", u8::from(batch_norm));
            s.push("activation", activation.darknet_name());
            s
        }
        &LayerSpec::MaxPool { size, stride } => {
            let mut s = Section::new("maxpool");
            s.push("size", size);
            s.push("stride", stride);
            s
        }
        LayerSpec::Route { layers } => {
            let mut s = Section::new("route");
            let list: Vec<String> = layers.iter().map(|l| l.to_string()).collect();
            s.push("layers", list.join(","));
            s
        }
        &LayerSpec::Reorg { stride, kind } => {
            let mut s = Section::new("reorg");
            s.push("stride", stride);
            // Darknet's kind is the default and stays implicit, so that Darknet reads the layer.
            if kind == ReorgKind::SpaceToDepth {
                s.push("kind", "space_to_depth");
            }
            s
        }
        LayerSpec::GlobalAvgPool => Section::new("avgpool"),
        LayerSpec::Softmax => Section::new("softmax"),
    }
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
