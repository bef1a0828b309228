//! A reader for the subset of Python's pickle format (protocols 0–5, binary opcodes) that
//! `torch.save` writes for state_dicts and plain checkpoint dicts.
//!
//! Nothing is executed: globals are recorded by name, and only the few callables torch uses to
//! rebuild containers and tensors are interpreted (`collections.OrderedDict`,
//! `torch._utils._rebuild_tensor{,_v2}`, `torch._utils._rebuild_parameter`). Any other
//! `callable(*args)` becomes a [`Value::Object`] that callers may ignore. Persistent ids (torch's
//! storages) become [`Value::Storage`] when they have torch's layout.

use std::collections::HashMap;

use crate::raw::DType;

/// Where a tensor's elements live: a storage record of the checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct StorageRef {
    /// The record name (`archive/data/<key>` in zip files, the storage key in legacy files).
    pub key: String,
    /// Element type, from the storage class (`torch.FloatStorage` → F32).
    pub dtype: DType,
    /// Number of elements the storage holds.
    pub numel: usize,
    /// Legacy files only: `(view key, element offset, view numel)` when the storage is a view.
    pub view: Option<(String, usize, usize)>,
}

/// A tensor as the pickle describes it: a view into a storage.
#[derive(Debug, Clone, PartialEq)]
pub struct TensorRef {
    /// The backing storage.
    pub storage: StorageRef,
    /// Offset into the storage, in elements.
    pub offset: usize,
    /// Shape.
    pub shape: Vec<usize>,
    /// Strides, in elements.
    pub stride: Vec<usize>,
}

/// An unpickled value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// `None`.
    None,
    /// `True` / `False`.
    Bool(bool),
    /// An int that fits in i64.
    Int(i64),
    /// A larger int, as little-endian two's-complement bytes (e.g. torch's legacy magic number).
    BigInt(Vec<u8>),
    /// A float.
    Float(f64),
    /// A str.
    Str(String),
    /// bytes / a protocol-2 byte string.
    Bytes(Vec<u8>),
    /// A tuple.
    Tuple(Vec<Value>),
    /// A list.
    List(Vec<Value>),
    /// A dict or OrderedDict, in insertion order.
    Dict(Vec<(Value, Value)>),
    /// A reference to `module.name`.
    Global {
        /// Module path.
        module: String,
        /// Attribute name.
        name: String,
    },
    /// `callable(*args)` that this reader does not interpret, with any BUILD state.
    Object {
        /// What would have been called.
        callable: Box<Value>,
        /// Its arguments.
        args: Vec<Value>,
        /// The state a BUILD opcode attached, if any.
        state: Option<Box<Value>>,
    },
    /// A persistent id that is not a torch storage.
    PersistentId(Box<Value>),
    /// A torch storage from a persistent id.
    Storage(StorageRef),
    /// A tensor rebuilt by `torch._utils._rebuild_tensor_v2` and friends.
    Tensor(TensorRef),
}

impl Value {
    /// The string, when this is a `Str`.
    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::Str(s) => Some(s),
            _ => None,
        }
    }

    /// The integer, when this is an `Int` (or a `Bool`, as Python treats it).
    pub fn as_int(&self) -> Option<i64> {
        match *self {
            Value::Int(i) => Some(i),
            Value::Bool(b) => Some(i64::from(b)),
            _ => None,
        }
    }
}

/// What went wrong while reading a pickle.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PickleError {
    /// The stream ended inside an opcode or before STOP.
    #[error("pickle ends early at byte {pos}")]
    Truncated {
        /// Byte offset.
        pos: usize,
    },
    /// An opcode this reader does not implement.
    #[error("unsupported pickle opcode 0x{opcode:02x} at byte {pos}")]
    UnsupportedOpcode {
        /// The opcode byte.
        opcode: u8,
        /// Byte offset.
        pos: usize,
    },
    /// An opcode found the stack in a state it cannot use.
    #[error("malformed pickle at byte {pos}: {what}")]
    Malformed {
        /// Byte offset.
        pos: usize,
        /// What was expected.
        what: String,
    },
    /// A torch rebuild call had arguments of the wrong form.
    #[error("malformed torch tensor record at byte {pos}: {what}")]
    BadTensor {
        /// Byte offset.
        pos: usize,
        /// What was wrong.
        what: String,
    },
}

/// Reads one pickle from the start of `bytes`; returns the value and the number of bytes
/// consumed (legacy torch files hold several pickles back to back).
pub fn read(bytes: &[u8]) -> Result<(Value, usize), PickleError> {
    Machine::new(bytes).run()
}

/// A stack slot remembers which memo entry (if any) holds the same object, so that mutating a
/// memoised container (e.g. SETITEMS after BINPUT) also updates what BINGET returns later.
struct Slot {
    value: Value,
    memo: Option<u32>,
}

enum Entry {
    Mark,
    Item(Slot),
}

struct Machine<'a> {
    bytes: &'a [u8],
    pos: usize,
    op_pos: usize,
    stack: Vec<Entry>,
    memo: HashMap<u32, Value>,
}

fn item(value: Value) -> Entry {
    Entry::Item(Slot { value, memo: None })
}

impl<'a> Machine<'a> {
    fn new(bytes: &'a [u8]) -> Self {
        Self {
            bytes,
            pos: 0,
            op_pos: 0,
            stack: Vec::new(),
            memo: HashMap::new(),
        }
    }

    fn malformed(&self, what: impl Into<String>) -> PickleError {
        PickleError::Malformed {
            pos: self.op_pos,
            what: what.into(),
        }
    }

    fn bad_tensor(&self, what: impl Into<String>) -> PickleError {
        PickleError::BadTensor {
            pos: self.op_pos,
            what: what.into(),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&e| e <= self.bytes.len())
            .ok_or(PickleError::Truncated {
                pos: self.bytes.len(),
            })?;
        let s = &self.bytes[self.pos..end];
        self.pos = end;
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

    fn len_u64(&mut self) -> Result<usize, PickleError> {
        let n = self.u64()?;
        usize::try_from(n).map_err(|_| self.malformed("length does not fit in memory"))
    }

    /// A newline-terminated line (text opcodes GLOBAL, INT, …), without the newline.
    fn line(&mut self) -> Result<&'a [u8], PickleError> {
        let rest = &self.bytes[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(PickleError::Truncated {
                pos: self.bytes.len(),
            })?;
        self.pos += n + 1;
        Ok(&rest[..n])
    }

    fn utf8(&self, b: &[u8]) -> Result<String, PickleError> {
        String::from_utf8(b.to_vec()).map_err(|_| self.malformed("string is not UTF-8"))
    }

    fn push(&mut self, v: Value) {
        self.stack.push(item(v));
    }

    fn pop_slot(&mut self) -> Result<Slot, PickleError> {
        match self.stack.pop() {
            Some(Entry::Item(s)) => Ok(s),
            Some(Entry::Mark) => Err(self.malformed("unexpected MARK on the stack")),
            None => Err(self.malformed("stack underflow")),
        }
    }

    fn pop(&mut self) -> Result<Value, PickleError> {
        Ok(self.pop_slot()?.value)
    }

    fn top_slot(&mut self) -> Result<&mut Slot, PickleError> {
        match self.stack.last_mut() {
            Some(Entry::Item(s)) => Ok(s),
            _ => Err(PickleError::Malformed {
                pos: self.op_pos,
                what: "expected a value on the stack".into(),
            }),
        }
    }

    /// Pops everything above the topmost MARK, and the MARK.
    fn pop_to_mark(&mut self) -> Result<Vec<Value>, PickleError> {
        let mark = self
            .stack
            .iter()
            .rposition(|e| matches!(e, Entry::Mark))
            .ok_or_else(|| self.malformed("no MARK on the stack"))?;
        let items = self
            .stack
            .drain(mark..)
            .skip(1)
            .map(|e| match e {
                Entry::Item(s) => s.value,
                Entry::Mark => Value::None, // unreachable: `mark` is the topmost MARK
            })
            .collect();
        Ok(items)
    }

    /// Applies `f` to the top value and mirrors the result into its memo entry.
    fn mutate_top(
        &mut self,
        f: impl FnOnce(&mut Value) -> Result<(), String>,
    ) -> Result<(), PickleError> {
        let pos = self.op_pos;
        let slot = self.top_slot()?;
        f(&mut slot.value).map_err(|what| PickleError::Malformed { pos, what })?;
        if let Some(id) = slot.memo {
            let v = slot.value.clone();
            self.memo.insert(id, v);
        }
        Ok(())
    }

    fn memo_put(&mut self, id: u32) -> Result<(), PickleError> {
        let slot = self.top_slot()?;
        slot.memo = Some(id);
        let v = slot.value.clone();
        self.memo.insert(id, v);
        Ok(())
    }

    fn memo_get(&mut self, id: u32) -> Result<(), PickleError> {
        let v = self
            .memo
            .get(&id)
            .cloned()
            .ok_or_else(|| self.malformed(format!("memo entry {id} is not set")))?;
        self.stack.push(Entry::Item(Slot {
            value: v,
            memo: Some(id),
        }));
        Ok(())
    }

    fn run(mut self) -> Result<(Value, usize), PickleError> {
        loop {
            self.op_pos = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    // PROTO
                    let proto = self.u8()?;
                    if proto > 5 {
                        return Err(self.malformed(format!("pickle protocol {proto}")));
                    }
                }
                0x95 => {
                    // FRAME: only a length hint.
                    self.u64()?;
                }
                b'.' => {
                    let v = self.pop()?;
                    return Ok((v, self.pos));
                }
                b'(' => self.stack.push(Entry::Mark),
                b'0' => {
                    self.pop_slot()?;
                }
                b'1' => {
                    self.pop_to_mark()?;
                }
                b'2' => {
                    let s = self.top_slot()?;
                    let dup = Slot {
                        value: s.value.clone(),
                        memo: s.memo,
                    };
                    self.stack.push(Entry::Item(dup));
                }
                b'N' => self.push(Value::None),
                0x88 => self.push(Value::Bool(true)),
                0x89 => self.push(Value::Bool(false)),
                b'J' => {
                    let v = self.u32()? as i32;
                    self.push(Value::Int(i64::from(v)));
                }
                b'K' => {
                    let v = self.u8()?;
                    self.push(Value::Int(i64::from(v)));
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Value::Int(i64::from(v)));
                }
                0x8a | 0x8b => {
                    // LONG1 / LONG4: little-endian two's complement.
                    let n = if op == 0x8a {
                        usize::from(self.u8()?)
                    } else {
                        self.u32()? as usize
                    };
                    let b = self.take(n)?;
                    self.push(long_value(b));
                }
                b'I' => {
                    // INT (text): also encodes True/False as 01/00 in protocol 0.
                    let line = self.line()?;
                    let s = std::str::from_utf8(line).map_err(|_| self.malformed("INT text"))?;
                    let v = match s {
                        "01" => Value::Bool(true),
                        "00" => Value::Bool(false),
                        _ => Value::Int(s.trim().parse().map_err(|_| self.malformed("INT text"))?),
                    };
                    self.push(v);
                }
                b'G' => {
                    let b = self.take(8)?;
                    let mut a = [0u8; 8];
                    a.copy_from_slice(b);
                    self.push(Value::Float(f64::from_be_bytes(a)));
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s));
                }
                0x8c => {
                    let n = usize::from(self.u8()?);
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s));
                }
                0x8d => {
                    let n = self.len_u64()?;
                    let b = self.take(n)?;
                    let s = self.utf8(b)?;
                    self.push(Value::Str(s));
                }
                b'T' | b'B' => {
                    let n = self.u32()? as usize;
                    let b = self.take(n)?;
                    self.push(Value::Bytes(b.to_vec()));
                }
                b'U' | b'C' => {
                    let n = usize::from(self.u8()?);
                    let b = self.take(n)?;
                    self.push(Value::Bytes(b.to_vec()));
                }
                0x8e => {
                    let n = self.len_u64()?;
                    let b = self.take(n)?;
                    self.push(Value::Bytes(b.to_vec()));
                }
                b')' => self.push(Value::Tuple(Vec::new())),
                b']' => self.push(Value::List(Vec::new())),
                b'}' => self.push(Value::Dict(Vec::new())),
                b't' => {
                    let items = self.pop_to_mark()?;
                    self.push(Value::Tuple(items));
                }
                b'l' => {
                    let items = self.pop_to_mark()?;
                    self.push(Value::List(items));
                }
                b'd' => {
                    let items = self.pop_to_mark()?;
                    let pairs = pairs(items).map_err(|w| self.malformed(w))?;
                    self.push(Value::Dict(pairs));
                }
                0x85..=0x87 => {
                    let n = usize::from(op - 0x84);
                    let mut items = Vec::with_capacity(n);
                    for _ in 0..n {
                        items.push(self.pop()?);
                    }
                    items.reverse();
                    self.push(Value::Tuple(items));
                }
                b'a' => {
                    let v = self.pop()?;
                    self.mutate_top(|top| match top {
                        Value::List(l) => {
                            l.push(v);
                            Ok(())
                        }
                        _ => Err("APPEND to a non-list".into()),
                    })?;
                }
                b'e' => {
                    let items = self.pop_to_mark()?;
                    self.mutate_top(|top| match top {
                        Value::List(l) => {
                            l.extend(items);
                            Ok(())
                        }
                        _ => Err("APPENDS to a non-list".into()),
                    })?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.mutate_top(|top| set_items(top, vec![(k, v)]))?;
                }
                b'u' => {
                    let items = self.pop_to_mark()?;
                    let kv = pairs(items).map_err(|w| self.malformed(w))?;
                    self.mutate_top(|top| set_items(top, kv))?;
                }
                b'c' => {
                    let module = self.line()?;
                    let module = self.utf8(module)?;
                    let name = self.line()?;
                    let name = self.utf8(name)?;
                    self.push(Value::Global { module, name });
                }
                0x93 => {
                    let name = self.pop()?;
                    let module = self.pop()?;
                    match (module, name) {
                        (Value::Str(module), Value::Str(name)) => {
                            self.push(Value::Global { module, name })
                        }
                        _ => return Err(self.malformed("STACK_GLOBAL needs two strings")),
                    }
                }
                b'R' => {
                    let args = self.pop()?;
                    let callable = self.pop()?;
                    let args = match args {
                        Value::Tuple(a) => a,
                        _ => return Err(self.malformed("REDUCE arguments are not a tuple")),
                    };
                    let v = self.reduce(callable, args)?;
                    self.push(v);
                }
                0x81 => {
                    // NEWOBJ: cls.__new__(cls, *args)
                    let args = self.pop()?;
                    let cls = self.pop()?;
                    let args = match args {
                        Value::Tuple(a) => a,
                        _ => return Err(self.malformed("NEWOBJ arguments are not a tuple")),
                    };
                    let v = self.reduce(cls, args)?;
                    self.push(v);
                }
                b'b' => {
                    let state = self.pop()?;
                    self.mutate_top(|top| {
                        // OrderedDict `_metadata` and tensor/parameter state carry nothing the
                        // weights need; only opaque objects keep their state.
                        if let Value::Object { state: s, .. } = top {
                            *s = Some(Box::new(state));
                        }
                        Ok(())
                    })?;
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let v = self.persistent(pid)?;
                    self.push(v);
                }
                b'P' => {
                    let line = self.line()?;
                    let s = self.utf8(line)?;
                    self.push(Value::PersistentId(Box::new(Value::Str(s))));
                }
                b'q' => {
                    let id = u32::from(self.u8()?);
                    self.memo_put(id)?;
                }
                b'r' => {
                    let id = self.u32()?;
                    self.memo_put(id)?;
                }
                0x94 => {
                    let id = u32::try_from(self.memo.len())
                        .map_err(|_| self.malformed("memo too large"))?;
                    self.memo_put(id)?;
                }
                b'p' => {
                    let line = self.line()?;
                    let id = std::str::from_utf8(line)
                        .ok()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| self.malformed("PUT index"))?;
                    self.memo_put(id)?;
                }
                b'h' => {
                    let id = u32::from(self.u8()?);
                    self.memo_get(id)?;
                }
                b'j' => {
                    let id = self.u32()?;
                    self.memo_get(id)?;
                }
                b'g' => {
                    let line = self.line()?;
                    let id = std::str::from_utf8(line)
                        .ok()
                        .and_then(|s| s.parse().ok())
                        .ok_or_else(|| self.malformed("GET index"))?;
                    self.memo_get(id)?;
                }
                _ => {
                    return Err(PickleError::UnsupportedOpcode {
                        opcode: op,
                        pos: self.op_pos,
                    })
                }
            }
        }
    }

    /// Interprets the few callables torch uses; everything else is recorded.
    fn reduce(&self, callable: Value, args: Vec<Value>) -> Result<Value, PickleError> {
        let (module, name) = match &callable {
            Value::Global { module, name } => (module.as_str(), name.as_str()),
            _ => ("", ""),
        };
        match (module, name) {
            ("collections", "OrderedDict") if args.is_empty() => Ok(Value::Dict(Vec::new())),
            ("torch._utils", "_rebuild_tensor_v2") | ("torch._utils", "_rebuild_tensor") => {
                self.rebuild_tensor(args)
            }
            ("torch._utils", "_rebuild_parameter")
            | ("torch._utils", "_rebuild_parameter_with_state") => match args.into_iter().next() {
                Some(t @ Value::Tensor(_)) => Ok(t),
                _ => Err(self.bad_tensor("_rebuild_parameter without a tensor")),
            },
            _ => Ok(Value::Object {
                callable: Box::new(callable),
                args,
                state: None,
            }),
        }
    }

    fn rebuild_tensor(&self, args: Vec<Value>) -> Result<Value, PickleError> {
        if args.len() < 4 {
            return Err(self.bad_tensor(format!("{} arguments, expected ≥ 4", args.len())));
        }
        let mut it = args.into_iter();
        let storage = match it.next() {
            Some(Value::Storage(s)) => s,
            other => return Err(self.bad_tensor(format!("storage argument is {other:?}"))),
        };
        let offset = it
            .next()
            .and_then(|v| v.as_int())
            .and_then(|i| usize::try_from(i).ok())
            .ok_or_else(|| self.bad_tensor("storage offset is not a non-negative int"))?;
        let shape = self.int_tuple(it.next(), "size")?;
        let stride = self.int_tuple(it.next(), "stride")?;
        if shape.len() != stride.len() {
            return Err(self.bad_tensor(format!(
                "size has {} dims but stride has {}",
                shape.len(),
                stride.len()
            )));
        }
        Ok(Value::Tensor(TensorRef {
            storage,
            offset,
            shape,
            stride,
        }))
    }

    fn int_tuple(&self, v: Option<Value>, what: &str) -> Result<Vec<usize>, PickleError> {
        match v {
            Some(Value::Tuple(items)) => items
                .iter()
                .map(|i| i.as_int().and_then(|i| usize::try_from(i).ok()))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| self.bad_tensor(format!("{what} has a non-integer entry"))),
            other => Err(self.bad_tensor(format!("{what} is {other:?}, expected a tuple"))),
        }
    }

    /// torch's persistent ids: `('storage', storage_type, key, location, numel[, view_metadata])`.
    fn persistent(&self, pid: Value) -> Result<Value, PickleError> {
        let items = match &pid {
            Value::Tuple(items) if items.first().and_then(Value::as_str) == Some("storage") => {
                items
            }
            _ => return Ok(Value::PersistentId(Box::new(pid))),
        };
        if items.len() < 5 {
            return Err(self.bad_tensor("storage id with fewer than 5 fields"));
        }
        let dtype = match &items[1] {
            Value::Global { module, name } if module == "torch" => {
                if name == "UntypedStorage" {
                    DType::U8
                } else {
                    DType::from_torch_storage(name).ok_or_else(|| {
                        self.bad_tensor(format!("unknown storage type torch.{name}"))
                    })?
                }
            }
            other => return Err(self.bad_tensor(format!("storage type is {other:?}"))),
        };
        let key = match &items[2] {
            Value::Str(s) => s.clone(),
            Value::Int(i) => i.to_string(),
            other => return Err(self.bad_tensor(format!("storage key is {other:?}"))),
        };
        let numel = items[4]
            .as_int()
            .and_then(|i| usize::try_from(i).ok())
            .ok_or_else(|| self.bad_tensor("storage size is not a non-negative int"))?;
        let view = match items.get(5) {
            None | Some(Value::None) => None,
            Some(Value::Tuple(v)) if v.len() == 3 => {
                let vkey = v[0].as_str().map(str::to_owned);
                let off = v[1].as_int().and_then(|i| usize::try_from(i).ok());
                let n = v[2].as_int().and_then(|i| usize::try_from(i).ok());
                match (vkey, off, n) {
                    (Some(k), Some(o), Some(n)) => Some((k, o, n)),
                    _ => return Err(self.bad_tensor("malformed storage view metadata")),
                }
            }
            Some(other) => return Err(self.bad_tensor(format!("storage view is {other:?}"))),
        };
        Ok(Value::Storage(StorageRef {
            key,
            dtype,
            numel,
            view,
        }))
    }
}

fn long_value(b: &[u8]) -> Value {
    if b.is_empty() {
        return Value::Int(0);
    }
    if b.len() <= 8 {
        let fill = if b[b.len() - 1] & 0x80 != 0 { 0xff } else { 0 };
        let mut a = [fill; 8];
        a[..b.len()].copy_from_slice(b);
        Value::Int(i64::from_le_bytes(a))
    } else {
        Value::BigInt(b.to_vec())
    }
}

fn pairs(items: Vec<Value>) -> Result<Vec<(Value, Value)>, String> {
    if !items.len().is_multiple_of(2) {
        return Err("odd number of items for a dict".into());
    }
    let mut it = items.into_iter();
    let mut out = Vec::new();
    while let (Some(k), Some(v)) = (it.next(), it.next()) {
        out.push((k, v));
    }
    Ok(out)
}

fn set_items(target: &mut Value, kv: Vec<(Value, Value)>) -> Result<(), String> {
    match target {
        Value::Dict(d) => {
            for (k, v) in kv {
                // Python dict semantics: a repeated key replaces the value in place.
                if let Some(slot) = d.iter_mut().find(|(old, _)| *old == k) {
                    slot.1 = v;
                } else {
                    d.push((k, v));
                }
            }
            Ok(())
        }
        _ => Err("SETITEM(S) on a non-dict".into()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn binunicode(s: &str) -> Vec<u8> {
        let mut v = vec![b'X'];
        v.extend((s.len() as u32).to_le_bytes());
        v.extend(s.as_bytes());
        v
    }

    /// Hand-assembled protocol-2 pickle of
    /// `OrderedDict([('w', _rebuild_tensor_v2(pid('storage', FloatStorage, '0', 'cpu', 6), 0,
    /// (2, 3), (3, 1), False, OrderedDict())), ('n', 7)])` with memo use, as torch writes it.
    fn torch_like_pickle() -> Vec<u8> {
        let mut p = vec![0x80, 2];
        p.extend(b"ccollections\nOrderedDict\nq\x00)Rq\x01(");
        p.extend(binunicode("w"));
        p.extend(b"q\x02ctorch._utils\n_rebuild_tensor_v2\nq\x03((");
        p.extend(binunicode("storage"));
        p.extend(b"q\x04ctorch\nFloatStorage\nq\x05");
        p.extend(binunicode("0"));
        p.extend(binunicode("cpu"));
        p.extend(b"K\x06tq\x06QK\x00K\x02K\x03\x86K\x03K\x01\x86\x89h\x00)Rq\x07tq\x08Rq\x09");
        p.extend(binunicode("n"));
        p.extend(b"K\x07u}q\x0a");
        p.extend(binunicode("_metadata"));
        p.extend(b"h\x0asb.");
        p
    }

    #[test]
    fn reads_a_torch_state_dict_pickle() {
        let bytes = torch_like_pickle();
        let (v, used) = read(&bytes).unwrap();
        assert_eq!(used, bytes.len());
        let Value::Dict(entries) = v else {
            panic!("not a dict: {v:?}")
        };
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[0].0, Value::Str("w".into()));
        assert_eq!(
            entries[0].1,
            Value::Tensor(TensorRef {
                storage: StorageRef {
                    key: "0".into(),
                    dtype: DType::F32,
                    numel: 6,
                    view: None
                },
                offset: 0,
                shape: vec![2, 3],
                stride: vec![3, 1],
            })
        );
        assert_eq!(entries[1], (Value::Str("n".into()), Value::Int(7)));
    }

    #[test]
    fn memo_reflects_later_mutation() {
        // d = {}; memo[0] = d; d['a'] = 1; ([d fetched from memo]) → [{'a': 1}]
        let mut p = vec![0x80, 2, b'}', b'q', 0];
        p.extend(binunicode("a"));
        p.extend(b"K\x01s0]h\x00a.");
        let (v, _) = read(&p).unwrap();
        assert_eq!(
            v,
            Value::List(vec![Value::Dict(vec![(
                Value::Str("a".into()),
                Value::Int(1)
            )])])
        );
    }

    #[test]
    fn integers_floats_and_longs() {
        // (-2, 65535, 1.5, LONG1 0x1950a86a20f9469cfc6c (torch's legacy magic), True)
        let mut p = vec![0x80, 2, b'(', b'J'];
        p.extend((-2i32).to_le_bytes());
        p.extend(b"M\xff\xff");
        p.push(b'G');
        p.extend(1.5f64.to_be_bytes());
        p.extend([
            0x8a, 10, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19,
        ]);
        p.extend([0x88, b't', b'.']);
        let (v, _) = read(&p).unwrap();
        assert_eq!(
            v,
            Value::Tuple(vec![
                Value::Int(-2),
                Value::Int(65535),
                Value::Float(1.5),
                Value::BigInt(vec![
                    0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19
                ]),
                Value::Bool(true),
            ])
        );
        assert_eq!(long_value(&[0xff]), Value::Int(-1));
        assert_eq!(long_value(&[0xe8, 0x03]), Value::Int(1000));
    }

    #[test]
    fn unknown_callables_become_objects() {
        let p = b"\x80\x02cnumpy\nzeros\nK\x03\x85R}b.";
        let (v, _) = read(p).unwrap();
        match v {
            Value::Object {
                callable,
                args,
                state,
            } => {
                assert_eq!(
                    *callable,
                    Value::Global {
                        module: "numpy".into(),
                        name: "zeros".into()
                    }
                );
                assert_eq!(args, vec![Value::Int(3)]);
                assert_eq!(state.as_deref(), Some(&Value::Dict(vec![])));
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn errors_are_typed() {
        assert_eq!(read(b"\x80\x02K"), Err(PickleError::Truncated { pos: 3 }));
        assert_eq!(
            read(b"\x80\x02\xffK\x01."),
            Err(PickleError::UnsupportedOpcode {
                opcode: 0xff,
                pos: 2
            })
        );
        assert!(matches!(
            read(b"\x80\x02."),
            Err(PickleError::Malformed { .. })
        ));
        assert!(matches!(
            read(b"\x80\x02h\x05."),
            Err(PickleError::Malformed { .. })
        ));
        // A storage id whose type is not a torch storage class.
        let mut p = vec![0x80, 2, b'('];
        p.extend(binunicode("storage"));
        p.extend(b"cbuiltins\nint\n");
        p.extend(binunicode("0"));
        p.extend(binunicode("cpu"));
        p.extend(b"K\x01tQ.");
        assert!(matches!(read(&p), Err(PickleError::BadTensor { .. })));
    }
}
