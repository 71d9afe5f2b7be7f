//! Hand-written reader for the few `sentencepiece_model.proto` fields the
//! encoder needs. A full protobuf crate would pull in codegen for a file
//! format that has not changed in years; the wire format itself is tiny.
//!
//! proto2 semantics that matter for exact behaviour are kept: absent fields
//! take the .proto defaults (e.g. `remove_extra_whitespaces` defaults to
//! true), a repeated occurrence of a singular field overwrites it, a repeated
//! sub-message merges into the earlier one, and unknown enum values leave the
//! field at its default (C++ protobuf files them as unknown fields).

use super::error::SpmError;

/// `ModelProto.SentencePiece.Type`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum PieceType {
    Normal,
    Unknown,
    Control,
    UserDefined,
    Unused,
    Byte,
}

#[derive(Debug, Clone)]
pub(crate) struct Piece {
    /// Bytes, not `String`: proto2 C++ does not check UTF-8 and neither may we
    /// refuse a file the reference loads.
    pub piece: Vec<u8>,
    pub score: f32,
    pub kind: PieceType,
}

/// `TrainerSpec.ModelType`, as the raw enum number (1 UNIGRAM, 2 BPE, 3 WORD, 4 CHAR).
#[derive(Debug, Clone)]
pub(crate) struct TrainerSpec {
    pub model_type: i32,
    pub byte_fallback: bool,
    pub treat_whitespace_as_suffix: bool,
    pub unk_piece: Vec<u8>,
    pub bos_piece: Vec<u8>,
    pub eos_piece: Vec<u8>,
    pub pad_piece: Vec<u8>,
}

impl Default for TrainerSpec {
    fn default() -> Self {
        Self {
            model_type: 1,
            byte_fallback: false,
            treat_whitespace_as_suffix: false,
            unk_piece: b"<unk>".to_vec(),
            bos_piece: b"<s>".to_vec(),
            eos_piece: b"</s>".to_vec(),
            pad_piece: b"<pad>".to_vec(),
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct NormalizerSpec {
    pub name: String,
    pub precompiled_charsmap: Vec<u8>,
    pub add_dummy_prefix: bool,
    pub remove_extra_whitespaces: bool,
    pub escape_whitespaces: bool,
}

impl Default for NormalizerSpec {
    fn default() -> Self {
        Self {
            name: String::new(),
            precompiled_charsmap: Vec::new(),
            add_dummy_prefix: true,
            remove_extra_whitespaces: true,
            escape_whitespaces: true,
        }
    }
}

#[derive(Debug, Clone, Default)]
pub(crate) struct ModelProto {
    pub pieces: Vec<Piece>,
    pub trainer: TrainerSpec,
    pub normalizer: NormalizerSpec,
}

/// One decoded field: its number and payload.
enum Value<'a> {
    Varint(u64),
    Fixed32([u8; 4]),
    Bytes(&'a [u8]),
    /// fixed64: never used by the fields we read, only skipped.
    Fixed64,
}

/// Cursor over one message's bytes. `base` is where the message starts in the
/// file, so errors can point at an absolute offset.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
    base: usize,
}

impl<'a> Reader<'a> {
    fn new(buf: &'a [u8], base: usize) -> Self {
        Self { buf, pos: 0, base }
    }

    fn err(&self, what: &'static str) -> SpmError {
        SpmError::Corrupt {
            offset: self.base + self.pos,
            what,
        }
    }

    fn varint(&mut self) -> Result<u64, SpmError> {
        let mut v = 0u64;
        for shift in (0..64).step_by(7) {
            let Some(&b) = self.buf.get(self.pos) else {
                return Err(self.err("file ends inside a number"));
            };
            self.pos += 1;
            v |= u64::from(b & 0x7f) << shift;
            if b & 0x80 == 0 {
                return Ok(v);
            }
        }
        Err(self.err("number longer than 10 bytes"))
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], SpmError> {
        match self.pos.checked_add(n) {
            Some(end) if end <= self.buf.len() => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            _ => Err(self.err("file ends inside a field")),
        }
    }

    /// Next (field number, value, absolute offset of the value), or None at the end.
    fn next(&mut self) -> Result<Option<(u32, Value<'a>, usize)>, SpmError> {
        if self.pos >= self.buf.len() {
            return Ok(None);
        }
        let key = self.varint()?;
        let field = key >> 3;
        if field == 0 || field > u64::from(u32::MAX >> 3) {
            return Err(self.err("invalid field number"));
        }
        let at = self.base + self.pos;
        let value = match key & 7 {
            0 => Value::Varint(self.varint()?),
            1 => {
                self.take(8)?;
                Value::Fixed64
            }
            2 => {
                let len = self.varint()?;
                let len = usize::try_from(len).map_err(|_| self.err("field length too large"))?;
                let at = self.base + self.pos;
                return Ok(Some((field as u32, Value::Bytes(self.take(len)?), at)));
            }
            5 => {
                let b = self.take(4)?;
                Value::Fixed32([b[0], b[1], b[2], b[3]])
            }
            _ => return Err(self.err("unsupported protobuf wire type")),
        };
        Ok(Some((field as u32, value, at)))
    }
}

/// Each typed getter fails when a known field arrives with the wrong wire
/// type: the C++ parser rejects such a file too.
fn as_bytes<'a>(v: Value<'a>, r: &Reader) -> Result<&'a [u8], SpmError> {
    match v {
        Value::Bytes(b) => Ok(b),
        _ => Err(r.err("field has the wrong wire type")),
    }
}

fn as_bool(v: Value, r: &Reader) -> Result<bool, SpmError> {
    match v {
        Value::Varint(x) => Ok(x != 0),
        _ => Err(r.err("field has the wrong wire type")),
    }
}

fn as_enum(v: Value, r: &Reader) -> Result<i32, SpmError> {
    match v {
        // int32 enums are sign-extended to 64 bits on the wire.
        Value::Varint(x) => Ok(x as i64 as i32),
        _ => Err(r.err("field has the wrong wire type")),
    }
}

fn piece(buf: &[u8], base: usize) -> Result<Piece, SpmError> {
    let mut p = Piece {
        piece: Vec::new(),
        score: 0.0,
        kind: PieceType::Normal,
    };
    let mut r = Reader::new(buf, base);
    while let Some((field, v, _)) = r.next()? {
        match field {
            1 => p.piece = as_bytes(v, &r)?.to_vec(),
            2 => match v {
                Value::Fixed32(b) => p.score = f32::from_le_bytes(b),
                _ => return Err(r.err("piece score has the wrong wire type")),
            },
            3 => {
                p.kind = match as_enum(v, &r)? {
                    1 => PieceType::Normal,
                    2 => PieceType::Unknown,
                    3 => PieceType::Control,
                    4 => PieceType::UserDefined,
                    5 => PieceType::Unused,
                    6 => PieceType::Byte,
                    _ => p.kind,
                }
            }
            _ => {}
        }
    }
    Ok(p)
}

fn trainer(t: &mut TrainerSpec, buf: &[u8], base: usize) -> Result<(), SpmError> {
    let mut r = Reader::new(buf, base);
    while let Some((field, v, _)) = r.next()? {
        match field {
            3 => {
                let m = as_enum(v, &r)?;
                if (1..=4).contains(&m) {
                    t.model_type = m;
                }
            }
            24 => t.treat_whitespace_as_suffix = as_bool(v, &r)?,
            35 => t.byte_fallback = as_bool(v, &r)?,
            45 => t.unk_piece = as_bytes(v, &r)?.to_vec(),
            46 => t.bos_piece = as_bytes(v, &r)?.to_vec(),
            47 => t.eos_piece = as_bytes(v, &r)?.to_vec(),
            48 => t.pad_piece = as_bytes(v, &r)?.to_vec(),
            _ => {}
        }
    }
    Ok(())
}

fn normalizer(n: &mut NormalizerSpec, buf: &[u8], base: usize) -> Result<(), SpmError> {
    let mut r = Reader::new(buf, base);
    while let Some((field, v, _)) = r.next()? {
        match field {
            1 => n.name = String::from_utf8_lossy(as_bytes(v, &r)?).into_owned(),
            2 => n.precompiled_charsmap = as_bytes(v, &r)?.to_vec(),
            3 => n.add_dummy_prefix = as_bool(v, &r)?,
            4 => n.remove_extra_whitespaces = as_bool(v, &r)?,
            5 => n.escape_whitespaces = as_bool(v, &r)?,
            _ => {}
        }
    }
    Ok(())
}

/// Parse a serialized `ModelProto`.
pub(crate) fn parse(buf: &[u8]) -> Result<ModelProto, SpmError> {
    let mut m = ModelProto::default();
    let mut r = Reader::new(buf, 0);
    while let Some((field, v, at)) = r.next()? {
        match field {
            1 => m.pieces.push(piece(as_bytes(v, &r)?, at)?),
            2 => trainer(&mut m.trainer, as_bytes(v, &r)?, at)?,
            3 => normalizer(&mut m.normalizer, as_bytes(v, &r)?, at)?,
            _ => {}
        }
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_apply_when_fields_are_absent() {
        // One piece "a" (field 1, len 3: [field 1 len 1 'a']), nothing else.
        let m = parse(&[0x0a, 0x03, 0x0a, 0x01, b'a']).unwrap();
        assert_eq!(m.pieces.len(), 1);
        assert_eq!(m.pieces[0].piece, b"a");
        assert_eq!(m.pieces[0].kind, PieceType::Normal);
        assert_eq!(m.trainer.model_type, 1);
        assert!(m.normalizer.remove_extra_whitespaces && m.normalizer.add_dummy_prefix);
    }

    #[test]
    fn truncation_and_bad_wire_types_are_errors() {
        assert!(matches!(
            parse(&[0x0a, 0x05, 0x0a]),
            Err(SpmError::Corrupt { .. })
        ));
        assert!(parse(&[0x0b]).is_err(), "group wire type");
        assert!(parse(&[0x08, 0x01]).is_err(), "pieces as a varint");
        assert!(parse(&[0xff; 11]).is_err(), "overlong varint");
    }
}
