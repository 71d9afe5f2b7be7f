//! Python values into the engine's inputs: camera frames, the state, noise, the RTC
//! remainder and raw-input dicts — checked here only for what the engine cannot see (dtype,
//! layout, byte order, NaN in a state); lengths, camera names and tensor names are left to
//! the engine, so its messages are the ones `vla` prints.

use std::io::Write;

use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use vla_core::rtc::{RtcSettings, Schedule};
use vla_robot::RgbImage;

use crate::error::{input_error, vla_error};

/// A numpy array (or anything `numpy.asarray` takes) and its dtype's kind letter.
fn as_array<'py>(what: &str, value: &Bound<'py, PyAny>) -> PyResult<(Bound<'py, PyAny>, String)> {
    let numpy = value.py().import("numpy")?;
    let array = numpy
        .call_method1("asarray", (value,))
        .map_err(|e| input_error(format!("{what}: not an array ({e})")))?;
    let kind: String = array.getattr("dtype")?.getattr("kind")?.extract()?;
    if kind != "b"
        && kind != "O"
        && array
            .getattr("dtype")?
            .getattr("byteorder")?
            .extract::<String>()?
            == ">"
    {
        return Err(input_error(format!(
            "{what}: big-endian data; give a native-byte-order array (arr.astype(arr.dtype.newbyteorder('=')))"
        )));
    }
    Ok((array, kind))
}

fn dtype_name(array: &Bound<'_, PyAny>) -> PyResult<String> {
    array.getattr("dtype")?.str()?.extract()
}

/// A numeric array's shape and values as float32 (C order, whatever the strides).
pub fn f32_values(what: &str, value: &Bound<'_, PyAny>) -> PyResult<(Vec<usize>, Vec<f32>)> {
    let (array, kind) = as_array(what, value)?;
    if !matches!(kind.as_str(), "f" | "i" | "u") {
        return Err(input_error(format!(
            "{what}: dtype {}, expected numbers (float32)",
            dtype_name(&array)?
        )));
    }
    let numpy = value.py().import("numpy")?;
    let array = numpy.call_method1("ascontiguousarray", (array, "float32"))?;
    let array = array.downcast::<PyArrayDyn<f32>>()?.readonly();
    let shape = array.shape().to_vec();
    Ok((shape, array.as_slice()?.to_vec()))
}

/// The robot's state: a 1-D array (a leading batch axis of 1 is dropped, as lerobot batches
/// hold it), finite — the same refusal as `vla infer --state`.
pub fn state(value: &Bound<'_, PyAny>) -> PyResult<Vec<f32>> {
    let (shape, values) = f32_values("state", value)?;
    match shape.as_slice() {
        [_] | [1, _] => {}
        shape => {
            return Err(input_error(format!(
                "state has shape {shape:?}, expected one vector (n,)"
            )))
        }
    }
    if let Some((i, v)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(input_error(format!(
            "state value {i} is {v}; the state must be finite"
        )));
    }
    Ok(values)
}

/// One camera frame: uint8 H×W×3 as cameras give it (kept byte for byte), or float in [0, 1]
/// 3×H×W as lerobot batches hold it (round(x·255), as the openpi adapter does); either
/// dtype in either layout, leading axes of size 1 dropped.
pub fn frame(name: &str, value: &Bound<'_, PyAny>) -> PyResult<RgbImage> {
    let what = format!("camera `{name}`");
    let (array, kind) = as_array(&what, value)?;
    let mut shape: Vec<usize> = array.getattr("shape")?.extract()?;
    while shape.len() > 3 && shape[0] == 1 {
        shape.remove(0);
    }
    // H×W×3 first: a 3×W×3 frame is read as three rows of pixels.
    let (height, width, chw) = match shape.as_slice() {
        [h, w, 3] => (*h, *w, false),
        [3, h, w] => (*h, *w, true),
        other => {
            return Err(input_error(format!(
                "{what}: shape {other:?}; a frame is (H, W, 3) uint8 or (3, H, W) float in [0, 1]"
            )))
        }
    };
    let numpy = value.py().import("numpy")?;
    let bytes: Vec<u8> = match kind.as_str() {
        "u" if dtype_name(&array)? == "uint8" => {
            let array = numpy.call_method1("ascontiguousarray", (array,))?;
            array.downcast::<PyArrayDyn<u8>>()?.readonly().as_slice()?.to_vec()
        }
        "f" => {
            let (_, values) = f32_values(&what, &array)?;
            if let Some((i, v)) = values
                .iter()
                .enumerate()
                .find(|(_, v)| !(0.0..=1.0).contains(*v))
            {
                return Err(input_error(format!(
                    "{what}: value {v} at flat index {i} is outside [0, 1] (a float frame holds pixel/255)"
                )));
            }
            values.iter().map(|x| (x * 255.0).round() as u8).collect()
        }
        _ => {
            return Err(input_error(format!(
                "{what}: dtype {}; give uint8 (as cameras give frames) or float in [0, 1] (as lerobot batches hold them)",
                dtype_name(&array)?
            )))
        }
    };
    let image = if chw {
        RgbImage::from_chw(width, height, &bytes)
    } else {
        RgbImage::from_hwc(width, height, bytes)
    };
    image.map_err(|e| input_error(format!("{what}: {e}")))
}

/// The frames of `images` by camera name, in the dict's order.
pub fn frames(images: &Bound<'_, PyDict>) -> PyResult<Vec<(String, RgbImage)>> {
    images
        .iter()
        .map(|(key, value)| {
            let name: String = key
                .extract()
                .map_err(|_| input_error(format!("image key {key}: camera names are strings")))?;
            Ok((name.clone(), frame(&name, &value)?))
        })
        .collect()
}

/// A dict of arrays as a safetensors file, for the families' raw-input readers (the very
/// reader `vla infer --inputs` uses, so names, dtypes and shapes are checked once, alike).
/// bool arrays become the 0/1 uint8 masks the readers take.
pub fn raw_inputs_file(inputs: &Bound<'_, PyDict>) -> PyResult<tempfile::NamedTempFile> {
    let mut tensors = Vec::new();
    for (key, value) in inputs.iter() {
        let name: String = key
            .extract()
            .map_err(|_| input_error(format!("raw input key {key}: tensor names are strings")))?;
        let what = format!("raw input `{name}`");
        let (mut array, kind) = as_array(&what, &value)?;
        if kind == "b" {
            array = array.call_method1("astype", ("uint8",))?;
        }
        let dtype = match dtype_name(&array)?.as_str() {
            "float32" => safetensors::Dtype::F32,
            "float64" => safetensors::Dtype::F64,
            "float16" => safetensors::Dtype::F16,
            "int64" => safetensors::Dtype::I64,
            "int32" => safetensors::Dtype::I32,
            "int16" => safetensors::Dtype::I16,
            "int8" => safetensors::Dtype::I8,
            "uint8" => safetensors::Dtype::U8,
            other => {
                return Err(input_error(format!(
                    "{what}: dtype {other} has no safetensors equivalent"
                )))
            }
        };
        let shape: Vec<usize> = array.getattr("shape")?.extract()?;
        let numpy = value.py().import("numpy")?;
        let bytes: Vec<u8> = numpy
            .call_method1("ascontiguousarray", (array,))?
            .call_method0("tobytes")?
            .extract()?;
        tensors.push((name, dtype, shape, bytes));
    }
    let views = tensors
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            safetensors::tensor::TensorView::new(*dtype, shape.clone(), bytes)
                .map(|view| (name.clone(), view))
                .map_err(|e| input_error(format!("raw input `{name}`: {e}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    let bytes = safetensors::serialize(views, None).map_err(|e| input_error(e.to_string()))?;
    let mut file = tempfile::NamedTempFile::new().map_err(vla_error)?;
    file.write_all(&bytes).map_err(vla_error)?;
    file.flush().map_err(vla_error)?;
    Ok(file)
}

/// The keys `rtc=` takes: the remainder and its delay, and `vla infer`'s three settings.
const RTC_KEYS: [&str; 5] = ["prefix", "delay", "horizon", "schedule", "max_guidance"];

/// `rtc=dict(prefix=…, delay=…[, horizon=…, schedule=…, max_guidance=…])`: the remainder's
/// shape and values, the delay, and the settings (`--rtc-horizon`, `--rtc-schedule`,
/// `--rtc-max-guidance`; lerobot's `RTCConfig` defaults for those not given). An unknown key
/// is refused, so a misspelt setting is not silently the default.
pub fn rtc(rtc: &Bound<'_, PyDict>) -> PyResult<(Vec<usize>, Vec<f32>, usize, RtcSettings)> {
    let usage = || input_error("rtc: give dict(prefix=<unexecuted actions>, delay=<steps>)");
    for key in rtc.keys() {
        let known = key
            .extract::<String>()
            .is_ok_and(|k| RTC_KEYS.contains(&k.as_str()));
        if !known {
            return Err(input_error(format!(
                "rtc: unknown key {} (known: {})",
                key.repr()?,
                RTC_KEYS.join(", ")
            )));
        }
    }
    let prefix = rtc.get_item("prefix")?.ok_or_else(usage)?;
    let delay: usize = rtc
        .get_item("delay")?
        .ok_or_else(usage)?
        .extract()
        .map_err(|_| input_error("rtc delay: a whole number of control steps ≥ 0"))?;
    let (shape, values) = f32_values("rtc prefix", &prefix)?;
    let mut settings = RtcSettings::default();
    if let Some(horizon) = rtc.get_item("horizon")? {
        settings.execution_horizon = horizon
            .extract()
            .map_err(|_| input_error("rtc horizon: a whole number of actions ≥ 0"))?;
    }
    if let Some(schedule) = rtc.get_item("schedule")? {
        let text: String = schedule
            .extract()
            .map_err(|_| input_error("rtc schedule: zeros, ones, linear or exp"))?;
        settings.schedule = text
            .parse::<Schedule>()
            .map_err(|e| input_error(format!("rtc schedule `{text}`: {e}")))?;
    }
    if let Some(weight) = rtc.get_item("max_guidance")? {
        let weight: f64 = weight
            .extract()
            .map_err(|_| input_error("rtc max_guidance: a finite number ≥ 0"))?;
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(input_error(format!(
                "rtc max_guidance {weight}: a finite number ≥ 0"
            )));
        }
        settings.max_guidance_weight = weight;
    }
    Ok((shape, values, delay, settings))
}
