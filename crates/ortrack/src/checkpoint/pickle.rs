//! A restricted unpickler for PyTorch checkpoints.
//!
//! It understands the opcodes `torch.save` emits (pickle protocols 2 to 4) and builds
//! only plain values: numbers, strings, tuples, lists, dicts and tensor references.
//! Globals are looked up in a fixed allow-list (`collections.OrderedDict`,
//! `torch._utils._rebuild_tensor_v2`, `torch._utils._rebuild_parameter`, the
//! `torch.*Storage` types); any other global is refused with an error naming it, and
//! nothing is ever called, imported or executed.
//!
//! # Why not `candle_core::pickle`
//!
//! candle (already a dependency) has a pickle reader, but it accepts any global
//! silently: a `.pth` whose pickle calls `os.system` (built with Python's own
//! `pickle`, zipped as `archive/data.pkl`) reads as `Ok` with zero tensors through
//! `candle_core::pickle::read_all` and `read_all_with_key(.., Some("net"))`
//! (candle 0.11, measured), where this reader refuses it naming `os.system`. A
//! checkpoint that is not what it claims should be an error that says why, not an
//! empty model; and the fuzz suite holds this reader to bounded allocation.

use std::collections::HashMap;

/// Element type of a PyTorch storage (`torch.FloatStorage`, ...).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StorageDtype {
    F32,
    F64,
    F16,
    BF16,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl StorageDtype {
    fn from_storage_name(name: &str) -> Option<Self> {
        Some(match name {
            "FloatStorage" => Self::F32,
            "DoubleStorage" => Self::F64,
            "HalfStorage" => Self::F16,
            "BFloat16Storage" => Self::BF16,
            "LongStorage" => Self::I64,
            "IntStorage" => Self::I32,
            "ShortStorage" => Self::I16,
            "CharStorage" => Self::I8,
            "ByteStorage" => Self::U8,
            "BoolStorage" => Self::Bool,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub(crate) fn size(self) -> usize {
        match self {
            Self::F64 | Self::I64 => 8,
            Self::F32 | Self::I32 => 4,
            Self::F16 | Self::BF16 | Self::I16 => 2,
            Self::I8 | Self::U8 | Self::Bool => 1,
        }
    }

    /// Whether the storage holds floating-point values (the only ones loaded as weights).
    pub(crate) fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64 | Self::F16 | Self::BF16)
    }
}

/// A tensor as the pickle describes it: a view into a storage file of the archive.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TensorRef {
    /// Storage key: the file `data/<key>` of the archive.
    pub key: String,
    pub dtype: StorageDtype,
    /// Offset into the storage, in elements.
    pub offset: usize,
    pub shape: Vec<usize>,
    /// Strides in elements.
    pub stride: Vec<usize>,
}

/// The allow-listed globals.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Global {
    OrderedDict,
    RebuildTensorV2,
    RebuildParameter,
    Storage(StorageDtype),
}

/// A value built by the restricted unpickler.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    List(Vec<Value>),
    /// Ordered key/value pairs (dict and OrderedDict).
    Dict(Vec<(Value, Value)>),
    Global(Global),
    /// A persistent id `('storage', type, key, location, numel)` resolved to a storage.
    Storage {
        dtype: StorageDtype,
        key: String,
    },
    Tensor(TensorRef),
}

/// Why a pickle was refused or could not be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PickleError {
    /// The stream ended before `STOP`.
    #[error("pickle ends unexpectedly at byte {0} (truncated file?)")]
    Truncated(usize),
    /// An opcode outside what `torch.save` writes.
    #[error("unsupported pickle opcode 0x{op:02x} at byte {pos}")]
    UnsupportedOpcode {
        /// The opcode byte.
        op: u8,
        /// Its position in the stream.
        pos: usize,
    },
    /// A global that is not on the allow-list: never imported or called.
    #[error("refusing pickle global `{module}.{name}` at byte {pos}: only tensors and plain containers are allowed (collections.OrderedDict, torch._utils._rebuild_tensor_v2, torch.*Storage)")]
    ForbiddenGlobal {
        /// Module part of the global.
        module: String,
        /// Attribute part of the global.
        name: String,
        /// Position of the opcode.
        pos: usize,
    },
    /// The stream is well-formed pickle but not what a checkpoint contains.
    #[error("malformed pickle at byte {pos}: {what}")]
    Malformed {
        /// Position of the opcode.
        pos: usize,
        /// What went wrong.
        what: String,
    },
}

struct Unpickler<'a> {
    data: &'a [u8],
    pos: usize,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u64, Value>,
    /// Value nodes still allowed to be copied by DUP and the memo: a pickle
    /// that gets a memoised value into itself repeatedly doubles in size per
    /// opcode, so copies are bounded by a multiple of the input's length.
    copy_budget: usize,
}

/// Nodes of a value (strings and bytes count per 16 bytes), what copying it costs.
fn nodes(v: &Value) -> usize {
    match v {
        Value::Str(s) => 1 + s.len() / 16,
        Value::Bytes(b) => 1 + b.len() / 16,
        Value::Tuple(items) | Value::List(items) => 1 + items.iter().map(nodes).sum::<usize>(),
        Value::Dict(d) => 1 + d.iter().map(|(k, v)| nodes(k) + nodes(v)).sum::<usize>(),
        _ => 1,
    }
}

/// The deepest nesting of containers a pickle may build: a state dict in a
/// checkpoint is four or five levels deep, and every container is checked as it
/// gets its children, so the recursive walks over a value (its size, its drop, the
/// state-dict search) stay this shallow whatever the input.
const MAX_NESTING: usize = 64;

/// The most entries one dict may hold: keys are compared against the dict's
/// entries as they arrive (a later value replaces an earlier one, as in Python),
/// so this bounds that work; a checkpoint's state dict holds a few hundred.
const MAX_DICT_ENTRIES: usize = 1 << 14;

/// Whether `v` nests containers `limit` or more levels deep (a scalar is level 0,
/// an empty container level 1). Looks no deeper than `limit`.
fn nests_at_least(v: &Value, limit: usize) -> bool {
    if limit == 0 {
        return true;
    }
    match v {
        Value::Tuple(items) | Value::List(items) => {
            limit == 1 || items.iter().any(|x| nests_at_least(x, limit - 1))
        }
        Value::Dict(d) => {
            limit == 1
                || d.iter()
                    .any(|(k, x)| nests_at_least(k, limit - 1) || nests_at_least(x, limit - 1))
        }
        _ => false,
    }
}

/// Unpickles `data` with the restricted allow-list.
pub(crate) fn unpickle(data: &[u8]) -> Result<Value, PickleError> {
    Unpickler {
        data,
        pos: 0,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        copy_budget: data.len().saturating_mul(16).saturating_add(1 << 16),
    }
    .run()
}

fn malformed(pos: usize, what: impl Into<String>) -> PickleError {
    PickleError::Malformed {
        pos,
        what: what.into(),
    }
}

fn to_usize(v: &Value, pos: usize, what: &str) -> Result<usize, PickleError> {
    match v {
        Value::Int(i) if *i >= 0 => Ok(*i as usize),
        _ => Err(malformed(
            pos,
            format!("{what}: expected a non-negative int, got {v:?}"),
        )),
    }
}

fn to_usize_tuple(v: &Value, pos: usize, what: &str) -> Result<Vec<usize>, PickleError> {
    match v {
        Value::Tuple(items) | Value::List(items) => {
            items.iter().map(|x| to_usize(x, pos, what)).collect()
        }
        _ => Err(malformed(
            pos,
            format!("{what}: expected a tuple, got {v:?}"),
        )),
    }
}

impl Unpickler<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], PickleError> {
        if n > self.data.len() - self.pos {
            return Err(PickleError::Truncated(self.data.len()));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, PickleError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, PickleError> {
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(u64::from_le_bytes(a))
    }

    fn line(&mut self) -> Result<String, PickleError> {
        let start = self.pos;
        let rel = self.data[start..]
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(PickleError::Truncated(self.data.len()))?;
        self.pos = start + rel + 1;
        String::from_utf8(self.data[start..start + rel].to_vec())
            .map_err(|_| malformed(start, "non-UTF-8 text line"))
    }

    fn utf8(&mut self, n: usize) -> Result<String, PickleError> {
        let at = self.pos;
        let b = self.take(n)?.to_vec();
        String::from_utf8(b).map_err(|_| malformed(at, "invalid UTF-8 string"))
    }

    fn pop(&mut self, at: usize) -> Result<Value, PickleError> {
        self.stack
            .pop()
            .ok_or_else(|| malformed(at, "stack underflow"))
    }

    fn top_mut(&mut self, at: usize) -> Result<&mut Value, PickleError> {
        self.stack
            .last_mut()
            .ok_or_else(|| malformed(at, "stack underflow"))
    }

    fn pop_mark(&mut self, at: usize) -> Result<Vec<Value>, PickleError> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| malformed(at, "no MARK on the stack"))?;
        if m > self.stack.len() {
            return Err(malformed(at, "MARK above the stack top"));
        }
        Ok(self.stack.split_off(m))
    }

    /// Refuses `items` as the children of a container if one of them nests
    /// [`MAX_NESTING`] levels already (the container would be deeper than that).
    fn check_children(&self, items: &[Value], at: usize) -> Result<(), PickleError> {
        if items.iter().any(|v| nests_at_least(v, MAX_NESTING)) {
            return Err(malformed(
                at,
                format!("containers nested more than {MAX_NESTING} levels deep"),
            ));
        }
        Ok(())
    }

    /// Charges the copy of `v` to the copy budget.
    fn charge(&mut self, v: &Value, at: usize) -> Result<(), PickleError> {
        let n = nodes(v);
        if n > self.copy_budget {
            return Err(malformed(
                at,
                "the pickle copies more values than its size allows (a memo bomb?)",
            ));
        }
        self.copy_budget -= n;
        Ok(())
    }

    fn memo_put(&mut self, idx: u64, at: usize) -> Result<(), PickleError> {
        let v = self
            .stack
            .last()
            .ok_or_else(|| malformed(at, "memo put on empty stack"))?
            .clone();
        self.charge(&v, at)?;
        self.memo.insert(idx, v);
        Ok(())
    }

    fn memo_get(&mut self, idx: u64, at: usize) -> Result<(), PickleError> {
        let v = self
            .memo
            .get(&idx)
            .ok_or_else(|| malformed(at, format!("memo key {idx} not found")))?
            .clone();
        self.charge(&v, at)?;
        self.stack.push(v);
        Ok(())
    }

    fn global(&self, module: &str, name: &str, at: usize) -> Result<Global, PickleError> {
        let g = match (module, name) {
            ("collections", "OrderedDict") => Some(Global::OrderedDict),
            ("torch._utils", "_rebuild_tensor_v2") => Some(Global::RebuildTensorV2),
            ("torch._utils", "_rebuild_parameter") => Some(Global::RebuildParameter),
            ("torch", s) => StorageDtype::from_storage_name(s).map(Global::Storage),
            _ => None,
        };
        g.ok_or_else(|| PickleError::ForbiddenGlobal {
            module: module.to_string(),
            name: name.to_string(),
            pos: at,
        })
    }

    fn set_items(&mut self, items: Vec<Value>, at: usize) -> Result<(), PickleError> {
        if !items.len().is_multiple_of(2) {
            return Err(malformed(at, "odd number of SETITEMS values"));
        }
        self.check_children(&items, at)?;
        let Value::Dict(d) = self.top_mut(at)? else {
            return Err(malformed(at, "SETITEM(S) on a non-dict"));
        };
        let mut it = items.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            if let Some(slot) = d.iter_mut().find(|(dk, _)| *dk == k) {
                slot.1 = v;
            } else if d.len() >= MAX_DICT_ENTRIES {
                return Err(malformed(
                    at,
                    format!("a dict with more than {MAX_DICT_ENTRIES} entries"),
                ));
            } else {
                d.push((k, v));
            }
        }
        Ok(())
    }

    fn append(&mut self, items: Vec<Value>, at: usize) -> Result<(), PickleError> {
        self.check_children(&items, at)?;
        match self.top_mut(at)? {
            Value::List(l) => {
                l.extend(items);
                Ok(())
            }
            _ => Err(malformed(at, "APPEND(S) on a non-list")),
        }
    }

    fn persistent_load(&self, pid: Value, at: usize) -> Result<Value, PickleError> {
        let Value::Tuple(t) = pid else {
            return Err(malformed(at, "persistent id is not a tuple"));
        };
        match t.as_slice() {
            [Value::Str(tag), Value::Global(Global::Storage(dtype)), key, _location, _numel]
                if tag == "storage" =>
            {
                let key = match key {
                    Value::Str(s) => s.clone(),
                    Value::Int(i) => i.to_string(),
                    _ => return Err(malformed(at, "storage key is not a string")),
                };
                Ok(Value::Storage { dtype: *dtype, key })
            }
            _ => Err(malformed(at, format!("unsupported persistent id {t:?}"))),
        }
    }

    fn reduce(&mut self, func: Value, args: Value, at: usize) -> Result<Value, PickleError> {
        let Value::Global(g) = func else {
            return Err(malformed(at, "REDUCE on a value that is not a global"));
        };
        let Value::Tuple(args) = args else {
            return Err(malformed(at, "REDUCE arguments are not a tuple"));
        };
        match g {
            Global::OrderedDict => {
                if args.is_empty() {
                    Ok(Value::Dict(Vec::new()))
                } else {
                    Err(malformed(at, "OrderedDict called with arguments"))
                }
            }
            Global::RebuildTensorV2 => {
                if args.len() < 4 {
                    return Err(malformed(at, "_rebuild_tensor_v2 needs 4+ arguments"));
                }
                let Value::Storage { dtype, key } = &args[0] else {
                    return Err(malformed(
                        at,
                        "_rebuild_tensor_v2: first argument is not a storage",
                    ));
                };
                let offset = to_usize(&args[1], at, "storage offset")?;
                let shape = to_usize_tuple(&args[2], at, "tensor size")?;
                let stride = to_usize_tuple(&args[3], at, "tensor stride")?;
                if shape.len() != stride.len() {
                    return Err(malformed(at, "tensor size and stride differ in rank"));
                }
                Ok(Value::Tensor(TensorRef {
                    key: key.clone(),
                    dtype: *dtype,
                    offset,
                    shape,
                    stride,
                }))
            }
            Global::RebuildParameter => match args.into_iter().next() {
                Some(t @ Value::Tensor(_)) => Ok(t),
                _ => Err(malformed(
                    at,
                    "_rebuild_parameter: first argument is not a tensor",
                )),
            },
            Global::Storage(_) => Err(malformed(at, "storage types cannot be called")),
        }
    }

    fn run(mut self) -> Result<Value, PickleError> {
        loop {
            let at = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(malformed(at, format!("pickle protocol {proto}")));
                    }
                }
                0x95 => {
                    self.u64()?; // FRAME: length only
                }
                b'.' => return self.pop(at),
                b'(' => self.marks.push(self.stack.len()),
                b'}' => self.stack.push(Value::Dict(Vec::new())),
                b']' => self.stack.push(Value::List(Vec::new())),
                b')' => self.stack.push(Value::Tuple(Vec::new())),
                b'N' => self.stack.push(Value::None),
                0x88 => self.stack.push(Value::Bool(true)),
                0x89 => self.stack.push(Value::Bool(false)),
                b'K' => {
                    let v = self.u8()?;
                    self.stack.push(Value::Int(v as i64))
                }
                b'M' => {
                    let v = self.u16()?;
                    self.stack.push(Value::Int(v as i64))
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.stack.push(Value::Int(v as i64))
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?;
                    if n > 8 {
                        return Err(malformed(at, "LONG1 wider than 64 bits"));
                    }
                    let mut v: i64 = 0;
                    for (i, &byte) in b.iter().enumerate() {
                        v |= (byte as i64) << (8 * i);
                    }
                    if n > 0 && n < 8 && b[n - 1] & 0x80 != 0 {
                        v -= 1i64 << (8 * n);
                    }
                    self.stack.push(Value::Int(v))
                }
                b'I' => {
                    let l = self.line()?;
                    let v = match l.as_str() {
                        "00" => Value::Bool(false),
                        "01" => Value::Bool(true),
                        s => Value::Int(s.parse().map_err(|_| malformed(at, "bad INT"))?),
                    };
                    self.stack.push(v)
                }
                b'L' => {
                    let l = self.line()?;
                    let v = l
                        .trim_end_matches('L')
                        .parse()
                        .map_err(|_| malformed(at, "bad LONG"))?;
                    self.stack.push(Value::Int(v))
                }
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.stack.push(Value::Float(f64::from_be_bytes(a)))
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let s = self.utf8(n)?;
                    self.stack.push(Value::Str(s))
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let s = self.utf8(n)?;
                    self.stack.push(Value::Str(s))
                }
                0x8d => {
                    let n = self.u64()? as usize;
                    let s = self.utf8(n)?;
                    self.stack.push(Value::Str(s))
                }
                b'T' | b'B' => {
                    let n = self.u32()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(b))
                }
                b'U' | b'C' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(b))
                }
                0x8e => {
                    let n = self.u64()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.stack.push(Value::Bytes(b))
                }
                b'q' => {
                    let i = self.u8()? as u64;
                    self.memo_put(i, at)?
                }
                b'r' => {
                    let i = self.u32()? as u64;
                    self.memo_put(i, at)?
                }
                0x94 => {
                    let i = self.memo.len() as u64;
                    self.memo_put(i, at)?
                }
                b'h' => {
                    let i = self.u8()? as u64;
                    self.memo_get(i, at)?
                }
                b'j' => {
                    let i = self.u32()? as u64;
                    self.memo_get(i, at)?
                }
                b't' => {
                    let items = self.pop_mark(at)?;
                    self.check_children(&items, at)?;
                    self.stack.push(Value::Tuple(items))
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    if self.stack.len() < n {
                        return Err(malformed(at, "stack underflow"));
                    }
                    let items = self.stack.split_off(self.stack.len() - n);
                    self.check_children(&items, at)?;
                    self.stack.push(Value::Tuple(items))
                }
                b'l' => {
                    let items = self.pop_mark(at)?;
                    self.check_children(&items, at)?;
                    self.stack.push(Value::List(items))
                }
                b'd' => {
                    let items = self.pop_mark(at)?;
                    self.stack.push(Value::Dict(Vec::new()));
                    self.set_items(items, at)?
                }
                b's' => {
                    let v = self.pop(at)?;
                    let k = self.pop(at)?;
                    self.set_items(vec![k, v], at)?
                }
                b'u' => {
                    let items = self.pop_mark(at)?;
                    self.set_items(items, at)?
                }
                b'a' => {
                    let v = self.pop(at)?;
                    self.append(vec![v], at)?
                }
                b'e' => {
                    let items = self.pop_mark(at)?;
                    self.append(items, at)?
                }
                b'0' => {
                    self.pop(at)?;
                }
                b'1' => {
                    self.pop_mark(at)?;
                }
                b'2' => {
                    let v = self
                        .stack
                        .last()
                        .ok_or_else(|| malformed(at, "DUP on empty stack"))?
                        .clone();
                    self.charge(&v, at)?;
                    self.stack.push(v)
                }
                b'c' => {
                    let module = self.line()?;
                    let name = self.line()?;
                    let g = self.global(&module, &name, at)?;
                    self.stack.push(Value::Global(g))
                }
                0x93 => {
                    let name = self.pop(at)?;
                    let module = self.pop(at)?;
                    let (Value::Str(module), Value::Str(name)) = (module, name) else {
                        return Err(malformed(at, "STACK_GLOBAL operands are not strings"));
                    };
                    let g = self.global(&module, &name, at)?;
                    self.stack.push(Value::Global(g))
                }
                b'Q' => {
                    let pid = self.pop(at)?;
                    let v = self.persistent_load(pid, at)?;
                    self.stack.push(v)
                }
                b'R' => {
                    let args = self.pop(at)?;
                    let func = self.pop(at)?;
                    let v = self.reduce(func, args, at)?;
                    self.stack.push(v)
                }
                0x81 => {
                    // NEWOBJ cls args: only OrderedDict() can be built this way.
                    let args = self.pop(at)?;
                    let cls = self.pop(at)?;
                    let v = self.reduce(cls, args, at)?;
                    self.stack.push(v)
                }
                b'b' => {
                    // BUILD: object state (e.g. a state dict's `_metadata`): dropped.
                    self.pop(at)?;
                    self.top_mut(at)?;
                }
                _ => return Err(PickleError::UnsupportedOpcode { op, pos: at }),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plain_containers_round_trip() {
        // {'a': (1, -2, 'x'), 'b': [True, None, 1.5]} in protocol 2, written by CPython.
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'(', b'X', 1, 0, 0, 0, b'a'];
        p.extend([
            b'K', 1, b'J', 0xfe, 0xff, 0xff, 0xff, b'X', 1, 0, 0, 0, b'x', 0x87,
        ]);
        p.extend([b'X', 1, 0, 0, 0, b'b', b']', b'(', 0x88, b'N', b'G']);
        p.extend(1.5f64.to_be_bytes());
        p.extend([b'e', b'u', b'.']);
        let v = unpickle(&p).unwrap();
        assert_eq!(
            v,
            Value::Dict(vec![
                (
                    Value::Str("a".into()),
                    Value::Tuple(vec![Value::Int(1), Value::Int(-2), Value::Str("x".into())])
                ),
                (
                    Value::Str("b".into()),
                    Value::List(vec![Value::Bool(true), Value::None, Value::Float(1.5)])
                ),
            ])
        );
    }

    #[test]
    fn forbidden_global_is_refused_before_anything_runs() {
        // cos\nsystem\n(X...'echo pwned' tR.
        let mut p = b"\x80\x02cos\nsystem\nq\x00X\x0a\x00\x00\x00echo pwnedq\x01\x85R.".to_vec();
        let e = unpickle(&p).unwrap_err();
        assert!(
            matches!(&e, PickleError::ForbiddenGlobal { module, name, .. } if module == "os" && name == "system"),
            "{e}"
        );
        // Same through STACK_GLOBAL (protocol 4).
        p = b"\x80\x04\x8c\x08builtins\x8c\x04eval\x93.".to_vec();
        assert!(matches!(
            unpickle(&p).unwrap_err(),
            PickleError::ForbiddenGlobal { .. }
        ));
    }

    #[test]
    fn truncated_stream_is_an_error() {
        let p = b"\x80\x02}q\x00(X\x03\x00\x00".to_vec();
        assert!(matches!(unpickle(&p), Err(PickleError::Truncated(_))));
        // A length near usize::MAX (BINBYTES8) must not wrap the bounds check.
        let mut p = vec![0x80, 4, 0x8e];
        p.extend(u64::MAX.to_le_bytes());
        assert!(matches!(unpickle(&p), Err(PickleError::Truncated(_))));
    }

    #[test]
    fn a_memo_bomb_is_refused_in_bounded_memory() {
        // l = []; then 60 times: memo it, fetch it twice, make a pair: 2^60 nodes.
        let mut p = vec![0x80, 2, b']'];
        for _ in 0..60 {
            p.extend([b'q', 0, b'h', 0, 0x86]);
        }
        p.push(b'.');
        let e = unpickle(&p).unwrap_err().to_string();
        assert!(e.contains("memo bomb"), "{e}");
    }

    #[test]
    fn deep_nesting_is_refused_before_any_recursive_walk() {
        // [[[...]]] 200 000 lists deep, by APPEND, by TUPLE1 and by SETITEM: each
        // must fail at the 65th level, not overflow the stack (as dropping or
        // walking such a value recursively would).
        let n = 200_000;
        let mut lists = vec![0x80, 2];
        lists.extend(std::iter::repeat_n(b']', n));
        lists.extend(std::iter::repeat_n(b'a', n - 1));
        lists.push(b'.');
        let mut tuples = vec![0x80, 2, b')'];
        tuples.extend(std::iter::repeat_n(0x85, n));
        tuples.push(b'.');
        let mut dicts = vec![0x80, 2];
        for _ in 0..n {
            dicts.extend([b'}', b'K', 0]);
        }
        dicts.push(b'}');
        dicts.extend(std::iter::repeat_n(b's', n));
        dicts.push(b'.');
        for p in [&lists, &tuples, &dicts] {
            let e = unpickle(p).unwrap_err().to_string();
            assert!(e.contains("nested more than 64 levels"), "{e}");
        }
        // 64 levels are fine (a checkpoint needs about five).
        let mut ok = vec![0x80, 2, b')'];
        ok.extend(std::iter::repeat_n(0x85, MAX_NESTING - 1));
        ok.push(b'.');
        assert!(nests_at_least(&unpickle(&ok).unwrap(), MAX_NESTING));
    }

    #[test]
    fn a_dict_past_the_entry_bound_is_refused() {
        // {0: 0, 1: 1, ...} with distinct int keys, one SETITEM each.
        let mut p = vec![0x80, 2, b'}'];
        for i in 0..=MAX_DICT_ENTRIES as u32 {
            p.push(b'J');
            p.extend(i.to_le_bytes());
            p.extend([b'K', 0, b's']);
        }
        p.push(b'.');
        let e = unpickle(&p).unwrap_err().to_string();
        assert!(e.contains("more than 16384 entries"), "{e}");
        // A repeated key replaces its value and does not count again.
        let mut p = vec![0x80, 2, b'}'];
        for i in 0..=MAX_DICT_ENTRIES {
            p.extend([b'K', 7, b'K', (i % 200) as u8, b's']);
        }
        p.push(b'.');
        assert_eq!(
            unpickle(&p).unwrap(),
            Value::Dict(vec![(
                Value::Int(7),
                Value::Int((MAX_DICT_ENTRIES % 200) as i64)
            )])
        );
    }
}
