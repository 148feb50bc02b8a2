//! `modbots.v1.Network`, implemented by hand: each column kept as its packed wire bytes.
//!
//! The message's columns are packed repeated fields (`genome.proto`). prost's generated code
//! decodes such a field value by value into a `Vec` it grows as it goes, and to encode a job it
//! sizes every nested message once for each message around it, walking a centralized network's
//! 700 connections about five times. Those walks and varint loops were most of what a batched
//! job cost in `modbots bench-scheduler` (docs/proto.md, "Speed"). Here a column is the bytes of
//! its packed encoding: decoding a message copies each column in one piece, encoding writes it
//! in one piece, and its size is known without a walk. The values are read and written once, by
//! the conversion to and from the domain's network (`convert/genome.rs`), which also reports a
//! malformed column by its field's path.
//!
//! **The wire is unchanged.** The bytes are exactly what the packed fields encode to, so this
//! type reads and writes the same messages as generated code for `genome.proto` in any
//! language (tested against prost's own derive below), and the wire revision stays 2. Unpacked
//! values, which a protobuf decoder must also accept, are read and kept packed.

use prost::bytes::{Buf, BufMut};
use prost::encoding::{
    DecodeContext, WireType, check_wire_type, decode_varint, encode_key, encode_varint,
    encoded_len_varint, key_len, skip_field,
};
use prost::{DecodeError, Message};
use std::fmt;
use std::marker::PhantomData;

/// How a column's values are encoded: a protobuf scalar type.
pub trait Scalar {
    /// The Rust value.
    type Value: Copy;
    /// The wire type of one value sent unpacked.
    const UNPACKED: WireType;
    /// About how many bytes a value takes, to size a column for its values.
    const TYPICAL_BYTES: usize;
    /// Appends `value`'s packed encoding.
    fn put(value: Self::Value, out: &mut Vec<u8>);
    /// How many values `bytes` hold, counted without decoding them (exact for well-formed
    /// bytes; for others [`Scalar::take_all`] reports the fault when the values are read).
    fn count(bytes: &[u8]) -> usize;
    /// Every value of `bytes`, or the first fault, read in one loop over the column.
    fn take_all(bytes: &[u8]) -> Result<Vec<Self::Value>, Malformed>;
}

/// What is wrong with a column's bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Malformed {
    /// The bytes end inside a value.
    Truncated,
    /// A varint longer than 10 bytes, or above 64 bits.
    Overlong,
}

impl fmt::Display for Malformed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Malformed::Truncated => "the packed values end inside a value",
            Malformed::Overlong => "a packed varint is longer than 64 bits",
        })
    }
}

/// Reads a varint off the front of `bytes`: most are one byte.
#[inline(always)]
fn take_varint(bytes: &mut &[u8]) -> Result<u64, Malformed> {
    match bytes.split_first() {
        Some((&b, rest)) if b < 0x80 => {
            *bytes = rest;
            Ok(u64::from(b))
        }
        _ => take_long_varint(bytes),
    }
}

/// [`take_varint`] for a varint of two bytes or more.
fn take_long_varint(bytes: &mut &[u8]) -> Result<u64, Malformed> {
    let mut value = 0u64;
    for (i, &b) in bytes.iter().enumerate().take(10) {
        value |= u64::from(b & 0x7f) << (7 * i);
        if b < 0x80 {
            if i == 9 && b > 1 {
                return Err(Malformed::Overlong);
            }
            *bytes = &bytes[i + 1..];
            return Ok(value);
        }
    }
    Err(if bytes.len() >= 10 {
        Malformed::Overlong
    } else {
        Malformed::Truncated
    })
}

/// The values of a varint column: one ends at every byte without the continuation bit.
fn count_varints(bytes: &[u8]) -> usize {
    bytes.iter().filter(|&&b| b < 0x80).count()
}

/// Every varint of `bytes`, each as `value` makes it. A column whose values are all one byte
/// (enums, flags, small keys: the count then equals the length) is read in one pass without a
/// varint's branches.
#[inline(always)]
fn take_all_varints<T>(bytes: &[u8], value: impl Fn(u64) -> T) -> Result<Vec<T>, Malformed> {
    let count = count_varints(bytes);
    if count == bytes.len() {
        return Ok(bytes.iter().map(|&b| value(u64::from(b))).collect());
    }
    let mut values = Vec::with_capacity(count);
    let mut rest = bytes;
    while !rest.is_empty() {
        values.push(value(take_varint(&mut rest)?));
    }
    Ok(values)
}

/// Appends a varint to `out`.
#[inline]
fn put_varint(mut v: u64, out: &mut Vec<u8>) {
    while v >= 0x80 {
        out.push((v as u8) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// `sint64`: zigzag varints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SInt64;
/// `double`: 8 bytes each, little-endian.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Double;
/// An enum: `int32` varints (a negative value as ten bytes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Enum;
/// `bool`: a varint, 0 or 1 (any non-zero value reads as true, as protobuf's decoders do).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Bool;

impl Scalar for SInt64 {
    type Value = i64;
    const UNPACKED: WireType = WireType::Varint;
    const TYPICAL_BYTES: usize = 2;
    fn put(value: i64, out: &mut Vec<u8>) {
        put_varint(((value << 1) ^ (value >> 63)) as u64, out);
    }
    fn count(bytes: &[u8]) -> usize {
        count_varints(bytes)
    }
    fn take_all(bytes: &[u8]) -> Result<Vec<i64>, Malformed> {
        take_all_varints(bytes, unzigzag)
    }
}

/// A `sint64`'s value from its zigzag varint.
#[inline(always)]
fn unzigzag(v: u64) -> i64 {
    ((v >> 1) as i64) ^ -((v & 1) as i64)
}

impl Scalar for Double {
    type Value = f64;
    const UNPACKED: WireType = WireType::SixtyFourBit;
    const TYPICAL_BYTES: usize = 8;
    fn put(value: f64, out: &mut Vec<u8>) {
        out.extend_from_slice(&value.to_le_bytes());
    }
    fn count(bytes: &[u8]) -> usize {
        // A last value cut short counts, so that it is reported as such.
        bytes.len().div_ceil(8)
    }
    fn take_all(bytes: &[u8]) -> Result<Vec<f64>, Malformed> {
        let (values, rest) = bytes.as_chunks::<8>();
        if !rest.is_empty() {
            return Err(Malformed::Truncated);
        }
        Ok(values.iter().map(|&v| f64::from_le_bytes(v)).collect())
    }
}

impl Scalar for Enum {
    type Value = i32;
    const UNPACKED: WireType = WireType::Varint;
    const TYPICAL_BYTES: usize = 1;
    fn put(value: i32, out: &mut Vec<u8>) {
        put_varint(i64::from(value) as u64, out);
    }
    fn count(bytes: &[u8]) -> usize {
        count_varints(bytes)
    }
    fn take_all(bytes: &[u8]) -> Result<Vec<i32>, Malformed> {
        // As generated code reads an `int32`: the low 32 bits.
        take_all_varints(bytes, |v| v as i32)
    }
}

impl Scalar for Bool {
    type Value = bool;
    const UNPACKED: WireType = WireType::Varint;
    const TYPICAL_BYTES: usize = 1;
    fn put(value: bool, out: &mut Vec<u8>) {
        out.push(u8::from(value));
    }
    fn count(bytes: &[u8]) -> usize {
        count_varints(bytes)
    }
    fn take_all(bytes: &[u8]) -> Result<Vec<bool>, Malformed> {
        take_all_varints(bytes, |v| v != 0)
    }
}

/// One column: the packed encoding of its values.
pub struct Column<S> {
    bytes: Vec<u8>,
    kind: PhantomData<S>,
}

impl<S> Default for Column<S> {
    fn default() -> Self {
        Column::from_bytes(Vec::new())
    }
}

impl<S> Clone for Column<S> {
    fn clone(&self) -> Self {
        Column::from_bytes(self.bytes.clone())
    }
}

impl<S> PartialEq for Column<S> {
    fn eq(&self, other: &Self) -> bool {
        self.bytes == other.bytes
    }
}

impl<S: Scalar> fmt::Debug for Column<S>
where
    S::Value: fmt::Debug,
{
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.to_vec() {
            Ok(values) => f.debug_list().entries(values).finish(),
            Err(e) => write!(f, "<{e}: {:02x?}>", self.bytes),
        }
    }
}

impl<S> Column<S> {
    /// A column of these packed bytes, well-formed or not (the conversion checks them).
    pub fn from_bytes(bytes: Vec<u8>) -> Self {
        Column {
            bytes,
            kind: PhantomData,
        }
    }

    /// The packed bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Whether the column holds no values (and is then absent from the message).
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
}

impl<S: Scalar> Column<S> {
    /// An empty column with room for about `values` values.
    pub fn with_capacity(values: usize) -> Self {
        Column::from_bytes(Vec::with_capacity(values * S::TYPICAL_BYTES))
    }

    /// Appends a value.
    #[inline]
    pub fn push(&mut self, value: S::Value) {
        S::put(value, &mut self.bytes);
    }

    /// How many values the column holds (see [`Scalar::count`]).
    pub fn len(&self) -> usize {
        S::count(&self.bytes)
    }

    /// Every value, in order, or the first fault.
    pub fn to_vec(&self) -> Result<Vec<S::Value>, Malformed> {
        S::take_all(&self.bytes)
    }

    fn merge(
        &mut self,
        wire_type: WireType,
        buf: &mut impl Buf,
        ctx: DecodeContext,
    ) -> Result<(), DecodeError> {
        if wire_type == WireType::LengthDelimited {
            // A field may come in several pieces; they are concatenated.
            if self.bytes.is_empty() {
                return prost::encoding::bytes::merge(wire_type, &mut self.bytes, buf, ctx);
            }
            let mut piece = Vec::new();
            prost::encoding::bytes::merge(wire_type, &mut piece, buf, ctx)?;
            self.bytes.extend_from_slice(&piece);
            return Ok(());
        }
        // One value sent unpacked: kept in its packed form.
        check_wire_type(S::UNPACKED, wire_type)?;
        match wire_type {
            WireType::SixtyFourBit => {
                let mut v = 0.0;
                prost::encoding::double::merge(wire_type, &mut v, buf, ctx)?;
                self.bytes.extend_from_slice(&v.to_le_bytes());
            }
            _ => put_varint(decode_varint(buf)?, &mut self.bytes),
        }
        Ok(())
    }
}

/// A column of these values, sized for them from the iterator's length.
impl<S: Scalar> FromIterator<S::Value> for Column<S> {
    fn from_iter<I: IntoIterator<Item = S::Value>>(values: I) -> Self {
        let values = values.into_iter();
        let mut column = Column::with_capacity(values.size_hint().0);
        for v in values {
            column.push(v);
        }
        column
    }
}

/// `modbots.v1.Network`: a CTRNN genome as columns (`genome.proto`), each its packed bytes.
#[derive(Clone, PartialEq, Default, Debug)]
pub struct Network {
    /// Field 3, `repeated sint64`.
    pub node_keys: Column<SInt64>,
    /// Field 4, `repeated double`.
    pub biases: Column<Double>,
    /// Field 5, `repeated double`.
    pub responses: Column<Double>,
    /// Field 6, `repeated Activation`.
    pub activations: Column<Enum>,
    /// Field 7, `repeated Aggregation`.
    pub aggregations: Column<Enum>,
    /// Field 8, `repeated sint64`.
    pub sources: Column<SInt64>,
    /// Field 9, `repeated sint64`.
    pub targets: Column<SInt64>,
    /// Field 10, `repeated double`.
    pub weights: Column<Double>,
    /// Field 11, `repeated bool`.
    pub enabled: Column<Bool>,
}

/// The number of values of a network's node columns and of its connection columns, by name.
pub type Lengths = ([(&'static str, usize); 5], [(&'static str, usize); 4]);

/// The columns' field numbers and names, in field order (`genome.proto`).
const FIELDS: [(u32, &str); 9] = [
    (3, "node_keys"),
    (4, "biases"),
    (5, "responses"),
    (6, "activations"),
    (7, "aggregations"),
    (8, "sources"),
    (9, "targets"),
    (10, "weights"),
    (11, "enabled"),
];

impl Network {
    /// The columns' field names, in field order: the node columns, then the connection columns.
    pub const FIELD_NAMES: [&'static str; 9] = {
        let mut names = [""; 9];
        let mut i = 0;
        while i < names.len() {
            names[i] = FIELDS[i].1;
            i += 1;
        }
        names
    };

    /// Every column's packed bytes, in [`FIELDS`]' order.
    fn columns(&self) -> [&[u8]; 9] {
        let Network {
            node_keys,
            biases,
            responses,
            activations,
            aggregations,
            sources,
            targets,
            weights,
            enabled,
        } = self;
        [
            node_keys.as_bytes(),
            biases.as_bytes(),
            responses.as_bytes(),
            activations.as_bytes(),
            aggregations.as_bytes(),
            sources.as_bytes(),
            targets.as_bytes(),
            weights.as_bytes(),
            enabled.as_bytes(),
        ]
    }

    /// The byte length of each node column and of each connection column, in field order: no
    /// column holds more values than bytes, and these need no walk over the values.
    pub fn byte_lengths(&self) -> ([usize; 5], [usize; 4]) {
        let [a, b, c, d, e, f, g, h, i] = self.columns().map(<[u8]>::len);
        ([a, b, c, d, e], [f, g, h, i])
    }

    /// The number of values of each node column and of each connection column, by name: a
    /// table's columns must be equally long.
    pub fn lengths(&self) -> Lengths {
        let Network {
            node_keys,
            biases,
            responses,
            activations,
            aggregations,
            sources,
            targets,
            weights,
            enabled,
        } = self;
        let name = |i: usize| FIELDS[i].1;
        (
            [
                (name(0), node_keys.len()),
                (name(1), biases.len()),
                (name(2), responses.len()),
                (name(3), activations.len()),
                (name(4), aggregations.len()),
            ],
            [
                (name(5), sources.len()),
                (name(6), targets.len()),
                (name(7), weights.len()),
                (name(8), enabled.len()),
            ],
        )
    }
}

impl Message for Network {
    fn encode_raw(&self, buf: &mut impl BufMut) {
        for (&(tag, _), bytes) in FIELDS.iter().zip(self.columns()) {
            if !bytes.is_empty() {
                encode_key(tag, WireType::LengthDelimited, buf);
                encode_varint(bytes.len() as u64, buf);
                buf.put_slice(bytes);
            }
        }
    }

    fn merge_field(
        &mut self,
        tag: u32,
        wire_type: WireType,
        buf: &mut impl Buf,
        ctx: DecodeContext,
    ) -> Result<(), DecodeError> {
        match tag {
            3 => self.node_keys.merge(wire_type, buf, ctx),
            4 => self.biases.merge(wire_type, buf, ctx),
            5 => self.responses.merge(wire_type, buf, ctx),
            6 => self.activations.merge(wire_type, buf, ctx),
            7 => self.aggregations.merge(wire_type, buf, ctx),
            8 => self.sources.merge(wire_type, buf, ctx),
            9 => self.targets.merge(wire_type, buf, ctx),
            10 => self.weights.merge(wire_type, buf, ctx),
            11 => self.enabled.merge(wire_type, buf, ctx),
            _ => skip_field(wire_type, tag, buf, ctx),
        }
        .map_err(|mut e| {
            let name = FIELDS
                .iter()
                .find(|f| f.0 == tag)
                .map_or("unknown field", |f| f.1);
            e.push("Network", name);
            e
        })
    }

    fn encoded_len(&self) -> usize {
        FIELDS
            .iter()
            .zip(self.columns())
            .filter(|(_, bytes)| !bytes.is_empty())
            .map(|(&(tag, _), bytes)| {
                key_len(tag) + encoded_len_varint(bytes.len() as u64) + bytes.len()
            })
            .sum()
    }

    fn clear(&mut self) {
        *self = Network::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `modbots.v1.Network` as prost generates it from `genome.proto` (its derive), packed as
    /// proto3 packs repeated scalars.
    #[derive(Clone, PartialEq, prost::Message)]
    struct Generated {
        #[prost(sint64, repeated, tag = "3")]
        node_keys: Vec<i64>,
        #[prost(double, repeated, tag = "4")]
        biases: Vec<f64>,
        #[prost(double, repeated, tag = "5")]
        responses: Vec<f64>,
        #[prost(int32, repeated, tag = "6")]
        activations: Vec<i32>,
        #[prost(int32, repeated, tag = "7")]
        aggregations: Vec<i32>,
        #[prost(sint64, repeated, tag = "8")]
        sources: Vec<i64>,
        #[prost(sint64, repeated, tag = "9")]
        targets: Vec<i64>,
        #[prost(double, repeated, tag = "10")]
        weights: Vec<f64>,
        #[prost(bool, repeated, tag = "11")]
        enabled: Vec<bool>,
    }

    /// The same, every value sent unpacked (one field per value), as a decoder must accept.
    #[derive(Clone, PartialEq, prost::Message)]
    struct Unpacked {
        #[prost(sint64, repeated, packed = "false", tag = "3")]
        node_keys: Vec<i64>,
        #[prost(double, repeated, packed = "false", tag = "4")]
        biases: Vec<f64>,
        #[prost(double, repeated, packed = "false", tag = "5")]
        responses: Vec<f64>,
        #[prost(int32, repeated, packed = "false", tag = "6")]
        activations: Vec<i32>,
        #[prost(int32, repeated, packed = "false", tag = "7")]
        aggregations: Vec<i32>,
        #[prost(sint64, repeated, packed = "false", tag = "8")]
        sources: Vec<i64>,
        #[prost(sint64, repeated, packed = "false", tag = "9")]
        targets: Vec<i64>,
        #[prost(double, repeated, packed = "false", tag = "10")]
        weights: Vec<f64>,
        #[prost(bool, repeated, packed = "false", tag = "11")]
        enabled: Vec<bool>,
    }

    fn values<S: Scalar>(c: &Column<S>) -> Vec<S::Value> {
        c.to_vec().unwrap()
    }

    /// Hand-picked extremes (every varint length, negative enums, NaN and infinities) and
    /// random values of every magnitude; for even seeds, the targets are all one byte long.
    fn generated(seed: u64) -> Generated {
        let mut x = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        };
        let ints = |n: usize, next: &mut dyn FnMut() -> u64| -> Vec<i64> {
            let mut v = vec![0, 1, -1, 63, 64, -64, -65, i64::MAX, i64::MIN, 1 << 35];
            v.extend((0..n).map(|_| (next() as i64) >> (next() % 64)));
            v
        };
        let floats = |n: usize, next: &mut dyn FnMut() -> u64| -> Vec<f64> {
            let mut v = vec![0.0, -0.0, 1.5, f64::NAN, f64::INFINITY, f64::MIN_POSITIVE];
            v.extend((0..n).map(|_| f64::from_bits(next())));
            v
        };
        // Values of one byte each (-64..=63), so that a column is read the short way.
        let small = |n: usize, next: &mut dyn FnMut() -> u64| -> Vec<i64> {
            (0..n).map(|_| (next() % 128) as i64 - 64).collect()
        };
        let n = (seed % 50) as usize;
        Generated {
            node_keys: ints(n, &mut next),
            biases: floats(n, &mut next),
            responses: floats(n / 2, &mut next),
            activations: vec![0, 1, 3, -1, i32::MAX, i32::MIN, 200],
            aggregations: (0..n as i32).collect(),
            sources: ints(2 * n, &mut next),
            targets: if seed.is_multiple_of(2) {
                small(n + 3, &mut next)
            } else {
                ints(n + 3, &mut next)
            },
            weights: floats(2 * n, &mut next),
            enabled: (0..n).map(|i| i % 3 == 0).collect(),
        }
    }

    fn same(a: &Network, g: &Generated) {
        let bits = |v: Vec<f64>| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(values(&a.node_keys), g.node_keys);
        assert_eq!(bits(values(&a.biases)), bits(g.biases.clone()));
        assert_eq!(bits(values(&a.responses)), bits(g.responses.clone()));
        assert_eq!(values(&a.activations), g.activations);
        assert_eq!(values(&a.aggregations), g.aggregations);
        assert_eq!(values(&a.sources), g.sources);
        assert_eq!(values(&a.targets), g.targets);
        assert_eq!(bits(values(&a.weights)), bits(g.weights.clone()));
        assert_eq!(values(&a.enabled), g.enabled);
    }

    fn ours(g: &Generated) -> Network {
        Network {
            node_keys: g.node_keys.iter().copied().collect(),
            biases: g.biases.iter().copied().collect(),
            responses: g.responses.iter().copied().collect(),
            activations: g.activations.iter().copied().collect(),
            aggregations: g.aggregations.iter().copied().collect(),
            sources: g.sources.iter().copied().collect(),
            targets: g.targets.iter().copied().collect(),
            weights: g.weights.iter().copied().collect(),
            enabled: g.enabled.iter().copied().collect(),
        }
    }

    #[test]
    fn the_bytes_are_those_of_generated_code_both_ways() {
        for seed in 0..200 {
            let g = generated(seed);
            let wire = g.encode_to_vec();
            let n = ours(&g);
            // Written alike, byte for byte, and sized alike.
            assert!(n.encode_to_vec() == wire, "seed {seed}: other bytes");
            assert_eq!(n.encoded_len(), g.encoded_len());
            // Generated code's bytes read as the same values, and ours read back by it.
            let read = Network::decode(&wire[..]).unwrap();
            same(&read, &g);
            assert_eq!(read, n);
            let back = Generated::decode(&n.encode_to_vec()[..]).unwrap();
            assert!(
                back.encode_to_vec() == wire,
                "seed {seed}: read back otherwise"
            );
            // Unpacked values, and a column split over two fields, read as the same columns.
            let u = Unpacked {
                node_keys: g.node_keys.clone(),
                biases: g.biases.clone(),
                responses: g.responses.clone(),
                activations: g.activations.clone(),
                aggregations: g.aggregations.clone(),
                sources: g.sources.clone(),
                targets: g.targets.clone(),
                weights: g.weights.clone(),
                enabled: g.enabled.clone(),
            };
            assert_eq!(Network::decode(&u.encode_to_vec()[..]).unwrap(), n);
            let (a, b) = g.weights.split_at(g.weights.len() / 2);
            let mut split = Generated {
                weights: a.to_vec(),
                ..Generated::default()
            }
            .encode_to_vec();
            split.extend(
                Generated {
                    weights: b.to_vec(),
                    ..g.clone()
                }
                .encode_to_vec(),
            );
            assert_eq!(Network::decode(&split[..]).unwrap(), n);
        }
    }

    #[test]
    fn malformed_columns_are_found_when_read() {
        let mut truncated = Column::<SInt64>::from_iter([5, 1 << 40]);
        truncated.bytes.pop();
        assert_eq!(truncated.to_vec(), Err(Malformed::Truncated));
        assert_eq!(truncated.len(), 1);

        let overlong = Column::<Enum>::from_bytes(vec![0xff; 11]);
        assert_eq!(overlong.to_vec(), Err(Malformed::Overlong));
        let too_big = Column::<Bool>::from_bytes([vec![0xff; 9], vec![0x02]].concat());
        assert_eq!(too_big.to_vec(), Err(Malformed::Overlong));
        let largest = Column::<SInt64>::from_bytes([vec![0xff; 9], vec![0x01]].concat());
        assert_eq!(values(&largest), [i64::MIN]);

        let doubles = Column::<Double>::from_bytes(vec![0; 13]);
        assert_eq!(doubles.len(), 2);
        assert_eq!(doubles.to_vec(), Err(Malformed::Truncated));
        assert_eq!(
            values(&Column::<Double>::from_bytes(vec![0; 16])),
            [0.0, 0.0]
        );
    }

    #[test]
    fn a_field_of_the_wrong_wire_type_is_a_decode_error_naming_it() {
        // Field 10 (weights) sent as a varint.
        let e = Network::decode(&[10 << 3, 1][..]).unwrap_err();
        assert!(e.to_string().contains("weights"), "{e}");
        // A length running past the message.
        let e = Network::decode(&[(3 << 3) | 2, 9, 1][..]).unwrap_err();
        assert!(e.to_string().contains("node_keys"), "{e}");
    }
}
