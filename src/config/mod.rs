//! Model configuration in Darknet's `.cfg` syntax, with the anchor-distance head's own
//! `[anchor_distance]` section (docs/method.md §2-§6).
//!
//! [`cfg`](mod@cfg) reads and writes the syntax; [`model`] gives it meaning as a
//! [`ModelConfig`]: the input size, the network's layers ([`crate::network::NetworkSpec`],
//! each section read by its layer kind in [`crate::layers`]) and, for a detector, its
//! [`HeadConfig`] (the `[anchor_distance]` section). [`detector_cfg`] generates the text of a
//! detector, which reads back to the same configuration and writes to the same text.
//!
//! # Syntax
//!
//! `[section]` headers, `key=value` lines, whole-line `#` and `;` comments, blank lines;
//! whitespace around names and values is ignored, CRLF line ends are accepted. A key given
//! twice in a section, a key a section does not take and a section this engine does not know
//! are errors, so that a typo cannot silently change a model. Input over
//! [`cfg::MAX_CFG_BYTES`] (1 MiB) and values past the limits in [`model`] (filters, kernel
//! sizes, strides, layers, channels, total weights, k, classes) are errors too, as is a network
//! whose inference at the `[net]` size would need more than
//! [`crate::network::MAX_INFERENCE_BYTES`] (computed from the layers before anything is
//! allocated: [`crate::network::NetworkSpec::inference_memory`]). Every error is
//! a [`ConfigError`] naming the line, the section and the key, e.g.
//! `line 12, [convolutional] key "size": expected a positive integer (at most 31), got "3x"`.
//!
//! # Sections and keys
//!
//! - `[net]` (alias `[network]`), first: `width`, `height`, `channels` (required). Darknet's
//!   training keys ([`model::DARKNET_NET_KEYS`]: `batch`, `subdivisions`, `learning_rate`,
//!   `momentum`, `decay`, `policy`, `steps`, `angle`, `hue`, ...) are accepted, kept verbatim in
//!   [`ModelConfig::darknet_net_options`] and written back, but not used: this engine's
//!   training options come from the command line.
//! - The layer sections, one per layer kind: [`crate::layers`] lists every kind with its
//!   section, Darknet's aliases of it, its keys and their defaults; each kind reads and writes
//!   its own section ([`crate::layers::LayerKind`]).
//! - `[region]`, `[cost]`: Darknet's loss sections, after every layer. Recognised and kept
//!   verbatim in [`ModelConfig::darknet_output`] (their keys are Darknet's business and are
//!   not checked), never part of the network: so YOLOv2's `yolov2-voc.cfg` reads as its
//!   layers, and its anchors stay in the text for whoever wants them.
//! - `[anchor_distance]`, last, instead of `[region]`: `k`, `format=normal|log|squared`,
//!   `anchor_distances` (k metres, strictly ascending), `prior_boxes` (k pairs `w,h` relative
//!   to the image, in (0, 1]), `classes` (comma-separated names; one name means C = 0 score
//!   channels), `assignment=anchor_distance|box_iou` (anchor_distance),
//!   `distance_prior=anchor|none|box_mean` (anchor; `box_mean` needs `box_mean_distances`, k
//!   values), `distance_to=bottom|centre` (bottom), `reference_focal` (the canonical camera's
//!   `fy / height`; absent: metric distances), `distance_uncertainty=0|1` (0: whether each
//!   predictor also outputs its distance's log-variance), `box_3d=0|1` (0: whether each
//!   predictor also outputs its object's 3D dimensions and orientation, the distance then
//!   being fitted from them: [`crate::head::projection`]; not with `distance_uncertainty=1`)
//!   with `mean_dimensions` (one `height,width,length` triple in metres per class, the
//!   dimensions' reference). All combinations of assignment and prior
//!   are accepted: docs/method.md §6's baselines are `box_iou` with `none` or `box_mean`. Anchor
//!   distances are required even for baselines that do not use them as priors (the loss
//!   normalises by them). The network before it must end in a linear `[convolutional]` with
//!   `k (4 + 1 + 1 + C)` filters (`k (4 + 1 + 1 + C + 1)` with `distance_uncertainty=1`,
//!   `k (4 + 1 + 1 + C + 5)` with `box_3d=1`),
//!   and `width` and `height` must be multiples of 32.
//!
//! Defaults in parentheses are Darknet's (or ours for our keys). The writer writes every key,
//! defaults included.
//!
//! # Input sides
//!
//! [`crate::network::NetworkSpec::input_multiple`] is the least common multiple of every
//! layer's cumulative stride (32 for darknet19 and YOLOv2), and with a head also of 32;
//! `width` and `height` must be multiples of it. Spatial shapes at a given input are checked
//! by [`crate::network::Network::output_shapes`].
//!
//! # Layer names
//!
//! Tensor names are `{layer}.conv.weight`, `{layer}.bn.running_mean`, ... ([`crate::network`]),
//! so a cfg's layers are named by its topology, whatever the widths:
//!
//! - darknet19 and the anchor-distance head, with or without passthrough (also YOLOv2's
//!   `yolov2-voc.cfg`): the names of [`crate::network::NetworkSpec::detector`]: `backbone.0`
//!   .. `backbone.17` for the convolutions, `backbone.pool{i}` for the pools, `head.0` ..
//!   `head.3`, `passthrough.route`, `.conv`, `.reorg`, `.concat`;
//! - darknet19's classifier (`darknet19.cfg`, `darknet19_448.cfg`): those of
//!   [`crate::network::NetworkSpec::darknet19_classifier`]: `backbone.*`, `classifier`,
//!   `classifier.avgpool`, `classifier.softmax`;
//! - anything else: `layers.{i}`, i the layer's position (Darknet's layer index).
//!
//! Topology means kinds, kernel sizes, strides, paddings, batch norms, activations, reorgs and
//! route sources (resolved to absolute indices, so `layers=-9` and `layers=16` agree). The
//! writer puts `# layer i: name` before each layer.

pub mod cfg;
mod error;
mod head;
mod layers;
pub mod model;
pub(crate) mod values;

pub use error::ConfigError;
pub use model::{
    detector_cfg, Assignment, Box3d, DarknetSection, DistancePrior, HeadConfig, ModelConfig,
};
