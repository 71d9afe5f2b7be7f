//! Fuzzing what a websocket peer controls: the msgpack-numpy codec and the observation
//! decoder with its typed accessors. Seeded mutations of real client messages (the
//! openpi-client fixtures plus observations built here), each case under `catch_unwind` and
//! the allocation guard (see `tests/fuzz/harness.rs`): a bad frame must be a one-line error,
//! never a panic or an allocation sized by a length prefix instead of the bytes present.

#[path = "fuzz/entry.rs"]
mod entry;
#[path = "../../../tests/fuzz/harness.rs"]
mod harness;

use harness::{cases, corpus, mutate, run_cases, Rng, INTERESTING};
use vla_server::codec::{self, DType, NdArray, NpScalar, Value};
use vla_server::WireObservation;

fn fixture(name: &str) -> Vec<u8> {
    std::fs::read(format!(
        "{}/tests/fixtures/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .expect("fixture")
}

/// Valid client messages: the openpi-client fixtures, and observations in every layout and
/// dtype the accessors accept.
fn seeds() -> Vec<Vec<u8>> {
    let mut seeds: Vec<Vec<u8>> = [
        "obs_libero.msgpack",
        "dtypes.msgpack",
        "reply_openpi.msgpack",
        "truncated.msgpack",
    ]
    .iter()
    .map(|n| fixture(n))
    .collect();
    let hwc: Vec<u8> = (0..4 * 5 * 3).map(|i| (i * 7) as u8).collect();
    let chw_f32: Vec<f32> = (0..3 * 4 * 2).map(|i| i as f32 / 24.0).collect();
    let observation = WireObservation::new()
        .with(
            "observation/image",
            NdArray::from_u8(vec![4, 5, 3], hwc.clone()).unwrap(),
        )
        .with(
            "observation/wrist_image",
            NdArray::from_f32(vec![1, 3, 4, 2], &chw_f32).unwrap(),
        )
        .with(
            "observation/state",
            NdArray::from_f32(vec![1, 4], &[0.5, -1.0, 2.0, 0.0]).unwrap(),
        )
        .with(
            "observation/joints",
            NdArray::new(
                DType::I64,
                vec![2],
                [3i64.to_le_bytes(), (-4i64).to_le_bytes()].concat(),
            )
            .unwrap(),
        )
        .with("prompt", "pick up the cube")
        .with(
            "task",
            Value::NpScalar(NpScalar {
                dtype: DType::parse("<U4").unwrap(),
                value: Box::new(Value::Str("open".into())),
            }),
        )
        .with("step", Value::Float(3.5));
    seeds.push(observation.encode());
    let nested = WireObservation::new()
        .with(
            "observation",
            Value::map([
                (
                    "state",
                    Value::Array(vec![
                        Value::Int(1),
                        Value::Float(0.5),
                        Value::UInt(u64::MAX),
                    ]),
                ),
                (
                    "images",
                    Value::map([(
                        "base_0_rgb",
                        NdArray::from_u8(vec![2, 2, 3], vec![9; 12]).unwrap().into(),
                    )]),
                ),
            ]),
        )
        .with(
            "prompt",
            NdArray::new(
                DType::parse("<U3").unwrap(),
                vec![],
                "abc"
                    .chars()
                    .flat_map(|c| (c as u32).to_le_bytes())
                    .collect(),
            )
            .unwrap(),
        )
        .with("flag", Value::Bin(b"bytes".to_vec()));
    seeds.push(nested.encode());
    seeds
}

/// msgpack-aware edits: a length prefix (fixmap/fixarray/fixstr bits, or the 1/2/4 bytes after
/// bin/str/array/map 8/16/32) replaced by a huge or off-by-one one, a container marker swapped
/// for its 32-bit form claiming 2^32 - 1 elements, or a nesting bomb.
fn mutate_msgpack(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = mutate(rng, seeds, |_| 0);
    if rng.chance(1, 5) {
        return data;
    }
    let markers: Vec<usize> = (0..data.len())
        .filter(|&i| matches!(data[i], 0x80..=0xbf | 0xc4..=0xc6 | 0xd9..=0xdf))
        .collect();
    if markers.is_empty() {
        return data;
    }
    let at = *rng.pick(&markers);
    let width = match data[at] {
        0xc4 | 0xd9 => 1,
        0xc5 | 0xda | 0xdc | 0xde => 2,
        0xc6 | 0xdb | 0xdd | 0xdf => 4,
        _ => 0,
    };
    match rng.below(4) {
        0 if width > 0 => {
            let v = *rng.pick(INTERESTING);
            let be = v.to_be_bytes();
            for (k, b) in be[8 - width..].iter().enumerate() {
                if let Some(slot) = data.get_mut(at + 1 + k) {
                    *slot = *b;
                }
            }
        }
        0 | 1 => {
            if width == 0 {
                // fix types: the low bits are the length
                let mask = if data[at] >= 0xa0 { 0x1f } else { 0x0f };
                data[at] = (data[at] & !mask) | (rng.next_u64() as u8 & mask);
            } else {
                let k = at + width; // low byte of the length
                if let Some(slot) = data.get_mut(k) {
                    *slot = slot.wrapping_add(*rng.pick(&[1u8, 255, 2, 254]));
                }
            }
        }
        2 => {
            // A container claiming 2^32 - 1 entries, with the real ones after it.
            let marker = *rng.pick(&[0xddu8, 0xdf, 0xc6, 0xdb]);
            data.splice(at..at + 1, [marker, 0xff, 0xff, 0xff, 0xff]);
        }
        _ => {
            // Nesting bomb: arrays of one, deeper than MAX_DEPTH, or maps of one.
            let n = *rng.pick(&[63usize, 64, 65, 200, 5000]);
            let open = *rng.pick(&[0x91u8, 0x81]);
            let mut bomb = vec![open; n];
            if open == 0x81 {
                bomb = (0..n).flat_map(|_| [0x81u8, 0xa1, b'k']).collect();
            }
            data.splice(at..at, bomb);
        }
    }
    data
}

fn regressions() -> Vec<(&'static str, Vec<u8>)> {
    vec![
        ("empty", Vec::new()),
        // The peer's dtype text and keys went into the error reason raw, newlines included.
        ("dtype with a newline", {
            let v = Value::map([
                ("__ndarray__", Value::Bool(true)),
                ("data", Value::Bin(vec![0; 4])),
                ("dtype", Value::Str("<\n\n".into())),
                ("shape", Value::Array(vec![Value::Int(1)])),
            ]);
            codec::encode(&Value::map([("observation/state", v)])).unwrap()
        }),
        (
            "duplicate key with a newline",
            vec![0x82, 0xa2, b'a', b'\n', 0xc0, 0xa2, b'a', b'\n', 0xc0],
        ),
        (
            "key with a newline, asked for another",
            vec![0x81, 0xa2, b'a', b'\n', 0xc0],
        ),
        (
            "array32 claiming 2^32-1 elements",
            vec![0xdd, 0xff, 0xff, 0xff, 0xff, 0xc0],
        ),
        (
            "map32 claiming 2^32-1 entries",
            vec![0xdf, 0xff, 0xff, 0xff, 0xff, 0xa1, b'a', 0xc0],
        ),
        (
            "bin32 claiming 4 GiB",
            vec![0xc6, 0xff, 0xff, 0xff, 0xff, 0x00],
        ),
        ("nesting bomb", vec![0x91; 100_000]),
        ("ndarray shape claiming 10^12 elements", {
            let v = Value::map([
                ("__ndarray__", Value::Bool(true)),
                ("data", Value::Bin(vec![0; 4])),
                ("dtype", Value::Str("<f4".into())),
                (
                    "shape",
                    Value::Array(vec![Value::Int(1_000_000), Value::Int(1_000_000)]),
                ),
            ]);
            codec::encode(&Value::map([("observation/state", v)])).unwrap()
        }),
        ("ndarray shape overflowing usize", {
            let v = Value::map([
                ("__ndarray__", Value::Bool(true)),
                ("data", Value::Bin(vec![])),
                ("dtype", Value::Str("<U1000000000".into())),
                (
                    "shape",
                    Value::Array(vec![
                        Value::Int(i64::MAX),
                        Value::Int(i64::MAX),
                        Value::Int(0),
                    ]),
                ),
            ]);
            codec::encode(&Value::map([("prompt", v)])).unwrap()
        }),
    ]
}

#[test]
fn fuzz_codec_decode() {
    let seeds = seeds();
    let seed = 0x5eed_c0de;
    let inputs = corpus(seed, cases(100000), &seeds, &regressions(), |rng| {
        mutate_msgpack(rng, &seeds)
    });
    run_cases("server/codec::decode", seed, inputs, |bytes| {
        entry::codec_decode(bytes).into()
    });
}

#[test]
fn fuzz_observation_decode() {
    let seeds = seeds();
    let seed = 0x5eed_0b5e;
    let inputs = corpus(seed, cases(60000), &seeds, &regressions(), |rng| {
        mutate_msgpack(rng, &seeds)
    });
    run_cases("server/WireObservation", seed, inputs, |bytes| {
        entry::observation(bytes).into()
    });
}
