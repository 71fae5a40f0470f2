//! ONNX model files: the few protobuf messages a feed-forward graph of dense tensors needs
//! (`ModelProto`, `GraphProto`, `NodeProto`, `AttributeProto`, `TensorProto`,
//! `ValueInfoProto` with a static float tensor type), written by hand.
//!
//! Field numbers and types are those of `onnx.proto` (proto2). Repeated integers are written
//! one field per value (proto2's unpacked form, which every parser reads); floats of a tensor
//! go into `raw_data`, little-endian, as ONNX specifies. Only writing is needed here: what a
//! graph means (operators, attributes, shapes) is the caller's business; this module knows
//! the wire format alone.
//!
//! ```
//! use anchordist_weights::onnx::{Attribute, Graph, Model, Node, Tensor, ValueInfo};
//! let graph = Graph {
//!     name: "relu".into(),
//!     nodes: vec![Node::new("LeakyRelu", "act", &["x"], &["y"])
//!         .with(Attribute::float("alpha", 0.1))],
//!     initializers: vec![],
//!     inputs: vec![ValueInfo::float("x", &[1, 3])],
//!     outputs: vec![ValueInfo::float("y", &[1, 3])],
//! };
//! let bytes = Model::new(graph, 17).to_bytes();
//! assert_eq!(bytes[0], 0x08); // field 1 (ir_version), varint
//! ```

use std::io::{self, Write};
use std::path::Path;

/// The IR version written: 8, that of ONNX 1.12, whose newest default-domain opset is 17.
pub const IR_VERSION: i64 = 8;

/// `TensorProto.DataType.FLOAT`.
const FLOAT: i64 = 1;
/// `TensorProto.DataType.INT64`.
const INT64: i64 = 7;

/// Protobuf wire types.
#[derive(Clone, Copy)]
enum Wire {
    Varint = 0,
    Fixed32 = 5,
    Delimited = 2,
}

/// Writes protobuf fields to a byte sink.
struct Encoder<'a> {
    out: &'a mut dyn Write,
}

/// A sink that only counts: the length of a nested message before it is written.
struct Count(u64);

impl Write for Count {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        self.0 += bytes.len() as u64;
        Ok(bytes.len())
    }

    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

/// Appends the base-128 varint of `v` to `buf` and returns the bytes used.
fn varint(mut v: u64, buf: &mut [u8; 10]) -> usize {
    let mut n = 0;
    loop {
        let low = (v & 0x7f) as u8;
        v >>= 7;
        if v == 0 {
            buf[n] = low;
            return n + 1;
        }
        buf[n] = low | 0x80;
        n += 1;
    }
}

impl Encoder<'_> {
    fn raw_varint(&mut self, v: u64) -> io::Result<()> {
        let mut buf = [0; 10];
        let n = varint(v, &mut buf);
        self.out.write_all(&buf[..n])
    }

    fn key(&mut self, field: u32, wire: Wire) -> io::Result<()> {
        self.raw_varint(((field as u64) << 3) | wire as u64)
    }

    /// An `int64` or `int32` field (negative values as ten-byte two's complement, as protobuf
    /// does for both).
    fn int(&mut self, field: u32, v: i64) -> io::Result<()> {
        self.key(field, Wire::Varint)?;
        self.raw_varint(v as u64)
    }

    fn float(&mut self, field: u32, v: f32) -> io::Result<()> {
        self.key(field, Wire::Fixed32)?;
        self.out.write_all(&v.to_le_bytes())
    }

    fn bytes(&mut self, field: u32, v: &[u8]) -> io::Result<()> {
        self.key(field, Wire::Delimited)?;
        self.raw_varint(v.len() as u64)?;
        self.out.write_all(v)
    }

    /// A string field, left out when empty (proto2's absent optional reads as empty).
    fn string(&mut self, field: u32, v: &str) -> io::Result<()> {
        if v.is_empty() {
            return Ok(());
        }
        self.bytes(field, v.as_bytes())
    }

    fn message(&mut self, field: u32, m: &dyn Message) -> io::Result<()> {
        let mut count = Count(0);
        m.fields(&mut Encoder { out: &mut count })?;
        self.key(field, Wire::Delimited)?;
        self.raw_varint(count.0)?;
        m.fields(self)
    }
}

/// A protobuf message: its fields, in field order.
trait Message {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()>;
}

/// `ModelProto`: a graph, the operator set it uses and metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// The default domain's opset version.
    pub opset: i64,
    /// Who wrote the file.
    pub producer_name: String,
    /// The producer's version.
    pub producer_version: String,
    /// A description of the model.
    pub doc_string: String,
    /// The graph.
    pub graph: Graph,
    /// `metadata_props`: key-value pairs, in order.
    pub metadata: Vec<(String, String)>,
}

impl Model {
    /// A model of `graph` in the default domain's `opset`, with no producer, description or
    /// metadata.
    pub fn new(graph: Graph, opset: i64) -> Self {
        Self {
            opset,
            producer_name: String::new(),
            producer_version: String::new(),
            doc_string: String::new(),
            graph,
            metadata: Vec::new(),
        }
    }

    /// Writes the protobuf encoding to `out`.
    pub fn write(&self, out: &mut dyn Write) -> io::Result<()> {
        self.fields(&mut Encoder { out })
    }

    /// The protobuf encoding.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::new();
        self.write(&mut bytes).expect("writing to memory succeeds");
        bytes
    }

    /// Writes the model to `path` atomically ([`crate::write_atomic`]).
    pub fn save(&self, path: &Path) -> io::Result<()> {
        crate::write_atomic(path, |w| self.write(w))
    }
}

/// `OperatorSetIdProto` of the default domain.
struct OpsetId(i64);

impl Message for OpsetId {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.int(2, self.0)
    }
}

/// `StringStringEntryProto`.
struct Entry<'a>(&'a str, &'a str);

impl Message for Entry<'_> {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.string(1, self.0)?;
        e.string(2, self.1)
    }
}

impl Message for Model {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.int(1, IR_VERSION)?;
        e.string(2, &self.producer_name)?;
        e.string(3, &self.producer_version)?;
        e.string(6, &self.doc_string)?;
        e.message(7, &self.graph)?;
        e.message(8, &OpsetId(self.opset))?;
        for (key, value) in &self.metadata {
            e.message(14, &Entry(key, value))?;
        }
        Ok(())
    }
}

/// `GraphProto`: nodes in topological order, constant tensors, inputs and outputs.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Graph {
    /// The graph's name.
    pub name: String,
    /// The nodes, each after the nodes whose outputs it reads.
    pub nodes: Vec<Node>,
    /// Constant tensors (weights), referred to by name.
    pub initializers: Vec<Tensor>,
    /// The graph's inputs.
    pub inputs: Vec<ValueInfo>,
    /// The graph's outputs.
    pub outputs: Vec<ValueInfo>,
}

impl Message for Graph {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        for node in &self.nodes {
            e.message(1, node)?;
        }
        e.string(2, &self.name)?;
        for tensor in &self.initializers {
            e.message(5, tensor)?;
        }
        for input in &self.inputs {
            e.message(11, input)?;
        }
        for output in &self.outputs {
            e.message(12, output)?;
        }
        Ok(())
    }
}

/// `NodeProto`: one operator of the default domain.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    /// The node's name.
    pub name: String,
    /// The operator (`Conv`, `Relu`, ...).
    pub op_type: String,
    /// Names of the values it reads.
    pub inputs: Vec<String>,
    /// Names of the values it writes.
    pub outputs: Vec<String>,
    /// Its attributes.
    pub attributes: Vec<Attribute>,
}

impl Node {
    /// A node without attributes.
    pub fn new(op_type: &str, name: &str, inputs: &[&str], outputs: &[&str]) -> Self {
        Self {
            name: name.into(),
            op_type: op_type.into(),
            inputs: inputs.iter().map(|s| s.to_string()).collect(),
            outputs: outputs.iter().map(|s| s.to_string()).collect(),
            attributes: Vec::new(),
        }
    }

    /// The node with one more attribute.
    pub fn with(mut self, attribute: Attribute) -> Self {
        self.attributes.push(attribute);
        self
    }
}

impl Message for Node {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        for input in &self.inputs {
            e.bytes(1, input.as_bytes())?;
        }
        for output in &self.outputs {
            e.bytes(2, output.as_bytes())?;
        }
        e.string(3, &self.name)?;
        e.string(4, &self.op_type)?;
        for attribute in &self.attributes {
            e.message(5, attribute)?;
        }
        Ok(())
    }
}

/// `AttributeProto`: a named value of one of the types below.
#[derive(Debug, Clone, PartialEq)]
pub struct Attribute {
    /// The attribute's name.
    pub name: String,
    /// Its value.
    pub value: AttributeValue,
}

/// The value of an [`Attribute`].
#[derive(Debug, Clone, PartialEq)]
pub enum AttributeValue {
    /// `FLOAT`.
    Float(f32),
    /// `INT`.
    Int(i64),
    /// `INTS`.
    Ints(Vec<i64>),
    /// `STRING`.
    String(String),
}

impl Attribute {
    /// A float attribute.
    pub fn float(name: &str, v: f32) -> Self {
        Self {
            name: name.into(),
            value: AttributeValue::Float(v),
        }
    }

    /// An integer attribute.
    pub fn int(name: &str, v: i64) -> Self {
        Self {
            name: name.into(),
            value: AttributeValue::Int(v),
        }
    }

    /// A list-of-integers attribute.
    pub fn ints(name: &str, v: &[i64]) -> Self {
        Self {
            name: name.into(),
            value: AttributeValue::Ints(v.to_vec()),
        }
    }

    /// A string attribute.
    pub fn string(name: &str, v: &str) -> Self {
        Self {
            name: name.into(),
            value: AttributeValue::String(v.into()),
        }
    }
}

impl Message for Attribute {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.string(1, &self.name)?;
        // `AttributeType` values of onnx.proto.
        let kind = match &self.value {
            AttributeValue::Float(v) => {
                e.float(2, *v)?;
                1
            }
            AttributeValue::Int(v) => {
                e.int(3, *v)?;
                2
            }
            AttributeValue::String(v) => {
                e.bytes(4, v.as_bytes())?;
                3
            }
            AttributeValue::Ints(values) => {
                for &v in values {
                    e.int(8, v)?;
                }
                7
            }
        };
        e.int(20, kind)
    }
}

/// `TensorProto`: a named constant tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// The tensor's name.
    pub name: String,
    /// Its shape.
    pub dims: Vec<i64>,
    /// Its values, row-major.
    pub data: TensorData,
}

/// The values of a [`Tensor`].
#[derive(Debug, Clone, PartialEq)]
pub enum TensorData {
    /// `FLOAT`, stored in `raw_data`.
    Float(Vec<f32>),
    /// `INT64`, stored in `raw_data`.
    Int64(Vec<i64>),
}

impl Tensor {
    /// A float tensor.
    pub fn float(name: &str, dims: &[i64], values: Vec<f32>) -> Self {
        Self {
            name: name.into(),
            dims: dims.to_vec(),
            data: TensorData::Float(values),
        }
    }

    /// A one-dimensional int64 tensor (a shape, for `Reshape`).
    pub fn int64s(name: &str, values: &[i64]) -> Self {
        Self {
            name: name.into(),
            dims: vec![values.len() as i64],
            data: TensorData::Int64(values.to_vec()),
        }
    }
}

impl Message for Tensor {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        for &d in &self.dims {
            e.int(1, d)?;
        }
        let (kind, len) = match &self.data {
            TensorData::Float(v) => (FLOAT, 4 * v.len()),
            TensorData::Int64(v) => (INT64, 8 * v.len()),
        };
        e.int(2, kind)?;
        e.string(8, &self.name)?;
        e.key(9, Wire::Delimited)?;
        e.raw_varint(len as u64)?;
        match &self.data {
            TensorData::Float(v) if cfg!(target_endian = "little") => {
                e.out.write_all(bytemuck::cast_slice(v))
            }
            TensorData::Float(v) => v.iter().try_for_each(|x| e.out.write_all(&x.to_le_bytes())),
            TensorData::Int64(v) => v.iter().try_for_each(|x| e.out.write_all(&x.to_le_bytes())),
        }
    }
}

/// `ValueInfoProto` of a float tensor of static shape.
#[derive(Debug, Clone, PartialEq)]
pub struct ValueInfo {
    /// The value's name.
    pub name: String,
    /// Its shape.
    pub dims: Vec<i64>,
}

impl ValueInfo {
    /// A float tensor of shape `dims`.
    pub fn float(name: &str, dims: &[i64]) -> Self {
        Self {
            name: name.into(),
            dims: dims.to_vec(),
        }
    }
}

/// `TypeProto` holding a `TypeProto.Tensor` of FLOAT and a static shape.
struct TensorType<'a>(&'a [i64]);
/// `TypeProto.Tensor`.
struct TensorTypeBody<'a>(&'a [i64]);
/// `TensorShapeProto`.
struct Shape<'a>(&'a [i64]);
/// `TensorShapeProto.Dimension` with a `dim_value`.
struct Dim(i64);

impl Message for ValueInfo {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.string(1, &self.name)?;
        e.message(2, &TensorType(&self.dims))
    }
}

impl Message for TensorType<'_> {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.message(1, &TensorTypeBody(self.0))
    }
}

impl Message for TensorTypeBody<'_> {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.int(1, FLOAT)?;
        e.message(2, &Shape(self.0))
    }
}

impl Message for Shape<'_> {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        self.0.iter().try_for_each(|&d| e.message(1, &Dim(d)))
    }
}

impl Message for Dim {
    fn fields(&self, e: &mut Encoder<'_>) -> io::Result<()> {
        e.int(1, self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A decoded field: number and value (varints as u64, fixed32 as bits, delimited as bytes).
    #[derive(Debug, PartialEq)]
    enum Value<'a> {
        Varint(u64),
        Fixed32(u32),
        Bytes(&'a [u8]),
    }

    fn read_varint(bytes: &[u8], at: &mut usize) -> u64 {
        let (mut v, mut shift) = (0u64, 0);
        loop {
            let b = bytes[*at];
            *at += 1;
            v |= ((b & 0x7f) as u64) << shift;
            if b & 0x80 == 0 {
                return v;
            }
            shift += 7;
        }
    }

    /// A plain protobuf reader of one message's fields, for checking what was written.
    fn decode(bytes: &[u8]) -> Vec<(u32, Value<'_>)> {
        let mut at = 0;
        let mut out = Vec::new();
        while at < bytes.len() {
            let key = read_varint(bytes, &mut at);
            let field = (key >> 3) as u32;
            let value = match key & 7 {
                0 => Value::Varint(read_varint(bytes, &mut at)),
                5 => {
                    let v = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap());
                    at += 4;
                    Value::Fixed32(v)
                }
                2 => {
                    let len = read_varint(bytes, &mut at) as usize;
                    at += len;
                    Value::Bytes(&bytes[at - len..at])
                }
                w => panic!("wire type {w} is never written"),
            };
            out.push((field, value));
        }
        out
    }

    fn encode(m: &dyn Message) -> Vec<u8> {
        let mut bytes = Vec::new();
        m.fields(&mut Encoder { out: &mut bytes }).unwrap();
        bytes
    }

    fn bytes_of<'a>(fields: &[(u32, Value<'a>)], field: u32) -> Vec<&'a [u8]> {
        fields
            .iter()
            .filter_map(|(f, v)| match v {
                Value::Bytes(b) if *f == field => Some(*b),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn varints_have_protobufs_known_bytes_and_read_back() {
        let cases: [(u64, &[u8]); 6] = [
            (0, &[0x00]),
            (1, &[0x01]),
            (127, &[0x7f]),
            (128, &[0x80, 0x01]),
            (300, &[0xac, 0x02]),
            (
                u64::MAX,
                &[0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01],
            ),
        ];
        for (v, want) in cases {
            let mut buf = [0; 10];
            let n = varint(v, &mut buf);
            assert_eq!(&buf[..n], want, "{v}");
            assert_eq!(read_varint(&buf, &mut 0), v);
        }
        for v in (0..64).map(|s| 1u64 << s).chain([3, 1000, 1 << 35 | 5]) {
            let mut buf = [0; 10];
            let n = varint(v, &mut buf);
            let mut at = 0;
            assert_eq!((read_varint(&buf, &mut at), at), (v, n));
        }
    }

    #[test]
    fn fields_have_protobufs_known_bytes() {
        let mut bytes = Vec::new();
        let mut e = Encoder { out: &mut bytes };
        e.int(1, 150).unwrap(); // the protobuf guide's example: 08 96 01
        e.string(2, "testing").unwrap();
        e.int(3, -1).unwrap(); // int64 -1: ten bytes
        e.float(4, 1.0).unwrap();
        e.string(5, "").unwrap(); // an empty string is left out
        e.int(20, 7).unwrap(); // a two-byte key
        let mut want = vec![0x08, 0x96, 0x01, 0x12, 0x07];
        want.extend(b"testing");
        want.extend([
            0x18, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01,
        ]);
        want.extend([0x25, 0x00, 0x00, 0x80, 0x3f]);
        want.extend([0xa0, 0x01, 0x07]);
        assert_eq!(bytes, want);
    }

    #[test]
    fn nested_messages_carry_their_exact_length() {
        let info = ValueInfo::float("input", &[1, 3, 128, 416]);
        let bytes = encode(&info);
        let fields = decode(&bytes);
        assert_eq!(fields[0], (1, Value::Bytes(b"input")));
        // type -> tensor_type -> (elem_type FLOAT, shape -> dims).
        let ty = decode(bytes_of(&fields, 2)[0]);
        let tensor = decode(bytes_of(&ty, 1)[0]);
        assert_eq!(tensor[0], (1, Value::Varint(1)));
        let dims: Vec<Vec<(u32, Value)>> = bytes_of(&decode(bytes_of(&tensor, 2)[0]), 1)
            .into_iter()
            .map(decode)
            .collect();
        let values: Vec<_> = dims.iter().map(|d| &d[0]).collect();
        assert_eq!(
            values,
            [1, 3, 128, 416]
                .map(|v| (1, Value::Varint(v)))
                .iter()
                .collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_model_reads_back_field_by_field() {
        let weights = vec![0.5f32, -2.0, 3.25];
        let graph = Graph {
            name: "g".into(),
            nodes: vec![Node::new("Conv", "conv0", &["input", "w"], &["y"])
                .with(Attribute::ints("pads", &[1, 1, 1, 1]))
                .with(Attribute::float("alpha", 0.1))
                .with(Attribute::int("axis", -1))
                .with(Attribute::string("mode", "x"))],
            initializers: vec![
                Tensor::float("w", &[3, 1, 1, 1], weights.clone()),
                Tensor::int64s("shape", &[1, -1]),
            ],
            inputs: vec![ValueInfo::float("input", &[1, 1, 2, 2])],
            outputs: vec![ValueInfo::float("y", &[1, 3, 2, 2])],
        };
        let mut model = Model::new(graph, 17);
        model.producer_name = "anchordist".into();
        model.metadata.push(("key".into(), "value".into()));
        let bytes = model.to_bytes();
        let top = decode(&bytes);
        let numbers: Vec<u32> = top.iter().map(|(f, _)| *f).collect();
        assert_eq!(numbers, [1, 2, 7, 8, 14]);
        assert_eq!(top[0].1, Value::Varint(IR_VERSION as u64));
        assert_eq!(decode(bytes_of(&top, 8)[0]), [(2, Value::Varint(17))]);
        assert_eq!(
            decode(bytes_of(&top, 14)[0]),
            [(1, Value::Bytes(b"key")), (2, Value::Bytes(b"value"))]
        );
        let graph = decode(bytes_of(&top, 7)[0]);
        let node = decode(bytes_of(&graph, 1)[0]);
        assert_eq!(bytes_of(&node, 1), [b"input".as_slice(), b"w"]);
        assert_eq!(bytes_of(&node, 4), [b"Conv".as_slice()]);
        let attributes: Vec<_> = bytes_of(&node, 5).into_iter().map(decode).collect();
        assert_eq!(
            attributes[0],
            [
                (1, Value::Bytes(b"pads")),
                (8, Value::Varint(1)),
                (8, Value::Varint(1)),
                (8, Value::Varint(1)),
                (8, Value::Varint(1)),
                (20, Value::Varint(7))
            ]
        );
        assert_eq!(attributes[1][1], (2, Value::Fixed32(0.1f32.to_bits())));
        assert_eq!(attributes[1][2], (20, Value::Varint(1)));
        assert_eq!(attributes[2][1], (3, Value::Varint(u64::MAX)));
        assert_eq!(
            attributes[3][1..],
            [(4, Value::Bytes(b"x")), (20, Value::Varint(3))]
        );
        let tensors: Vec<_> = bytes_of(&graph, 5).into_iter().map(decode).collect();
        let raw: Vec<u8> = weights.iter().flat_map(|w| w.to_le_bytes()).collect();
        assert_eq!(
            tensors[0],
            [
                (1, Value::Varint(3)),
                (1, Value::Varint(1)),
                (1, Value::Varint(1)),
                (1, Value::Varint(1)),
                (2, Value::Varint(1)),
                (8, Value::Bytes(b"w")),
                (9, Value::Bytes(&raw))
            ]
        );
        let raw: Vec<u8> = [1i64, -1].iter().flat_map(|w| w.to_le_bytes()).collect();
        assert_eq!(
            tensors[1][1..],
            [
                (2, Value::Varint(7)),
                (8, Value::Bytes(b"shape")),
                (9, Value::Bytes(&raw))
            ]
        );
        assert_eq!(bytes_of(&graph, 11).len(), 1);
        assert_eq!(bytes_of(&graph, 12).len(), 1);
    }

    #[test]
    fn save_writes_the_encoding() {
        let dir = std::env::temp_dir().join(format!("wf-onnx-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.onnx");
        let model = Model::new(Graph::default(), 17);
        model.save(&path).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), model.to_bytes());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
