//! A restricted unpickler for hand_dapg demonstration files and DAPG's policies.
//!
//! [`parse`] reads exactly the subset of the pickle format (protocols 2-5) that
//! demonstration files use — lists, dicts, tuples, strings, numbers and numpy
//! arrays pickled through `numpy.core.multiarray._reconstruct` + `__setstate__` —
//! and refuses everything else. [`parse_torch_module`] also reads the pre-1.6
//! PyTorch modules DAPG's policies are (the few mjrl and torch globals they name,
//! listed in its `torch` submodule). Neither ever executes code: each accepts a fixed list of
//! globals and interprets them itself; any other global is refused by name.

use std::collections::HashMap;

/// A decoded pickle value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Value>),
    Tuple(Vec<Value>),
    /// Keys in file order.
    Dict(Vec<(Value, Value)>),
    /// A numpy array or a torch tensor.
    Array(NdArray),
    /// An instance of one of the allowed classes: its `module.Class` path and the
    /// state its `__dict__` was given (a dict).
    Object {
        class: String,
        state: Box<Value>,
    },
    /// A library function the file names (e.g. `torch.tanh`); never called.
    Function(String),
}

/// A numeric numpy array or torch tensor, converted to f64 in C order.
#[derive(Debug, Clone, PartialEq)]
pub struct NdArray {
    pub shape: Vec<usize>,
    pub data: Vec<f64>,
}

impl Value {
    /// The entry of a dict with a string key.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items
                .iter()
                .find(|(k, _)| matches!(k, Value::Str(s) if s == key))
                .map(|(_, v)| v),
            _ => None,
        }
    }

    pub fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Bytes(_) => "bytes",
            Value::List(_) => "list",
            Value::Tuple(_) => "tuple",
            Value::Dict(_) => "dict",
            Value::Array(_) => "numpy array",
            Value::Object { .. } => "object",
            Value::Function(_) => "function",
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[error("pickle byte {offset}: {message}")]
pub struct PickleError {
    pub offset: usize,
    pub message: String,
}

/// Objects under construction live in an arena so that BUILD can complete an
/// object that the memo also refers to.
#[derive(Debug, Clone)]
enum Object {
    Plain(Value),
    List(Vec<usize>),
    Tuple(Vec<usize>),
    Dict(Vec<(usize, usize)>),
    Global(Global),
    Dtype(Dtype),
    /// An array made by `_reconstruct`, waiting for BUILD to give it data.
    EmptyArray,
    Array(NdArray),
    /// NEWOBJ of an allowed class; BUILD gives it its state (an arena id).
    Instance {
        class: &'static str,
        state: Option<usize>,
    },
    /// A torch storage read from its legacy byte stream.
    Storage(Vec<f64>),
    /// A persistent id inside a legacy storage stream: the storage it stands for.
    StorageRef(torch::StorageRef),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Global {
    Reconstruct,
    NdarrayType,
    DtypeType,
    /// numpy >= 1.x with protocol 5: `_frombuffer(buffer, dtype, shape, order)`.
    FromBuffer,
    /// Protocol 2 from Python 3 writes bytes as `_codecs.encode(text, "latin1")`.
    CodecsEncode,
    /// The torch and mjrl names of [`parse_torch_module`].
    Torch(torch::TorchGlobal),
}

/// Which globals a parse accepts.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Allow {
    /// Demonstration files: numpy arrays only.
    Numpy,
    /// DAPG's policies: numpy plus the torch and mjrl names they use.
    TorchModule,
    /// The pickle inside a legacy torch storage stream: storage types only.
    TorchStorage,
}

#[derive(Debug, Clone, PartialEq)]
struct Dtype {
    kind: u8,
    size: usize,
    big_endian: bool,
}

enum Slot {
    Mark,
    Obj(usize),
}

struct Machine<'a> {
    bytes: &'a [u8],
    allow: Allow,
    pos: usize,
    op_start: usize,
    arena: Vec<Object>,
    stack: Vec<Slot>,
    memo: HashMap<u32, usize>,
}

/// Decodes a whole demonstration pickle (numpy arrays are its only globals).
pub fn parse(bytes: &[u8]) -> Result<Value, PickleError> {
    let mut m = Machine::new(bytes, Allow::Numpy);
    let root = m.run()?;
    m.finish(root, 0)
}

/// Decodes a pickled pre-1.6 PyTorch module of the kind DAPG's policies are:
/// classes become [`Value::Object`]s, tensors [`Value::Array`]s.
pub fn parse_torch_module(bytes: &[u8]) -> Result<Value, PickleError> {
    let mut m = Machine::new(bytes, Allow::TorchModule);
    let root = m.run()?;
    m.finish(root, 0)
}

impl<'a> Machine<'a> {
    fn new(bytes: &'a [u8], allow: Allow) -> Self {
        Machine {
            bytes,
            allow,
            pos: 0,
            op_start: 0,
            arena: Vec::new(),
            stack: Vec::new(),
            memo: HashMap::new(),
        }
    }

    fn error(&self, message: impl Into<String>) -> PickleError {
        PickleError {
            offset: self.op_start,
            message: message.into(),
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], PickleError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|&end| end <= self.bytes.len());
        let end = end.ok_or_else(|| self.error(format!("truncated: needs {n} more bytes")))?;
        let slice = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(slice)
    }

    fn u8(&mut self) -> Result<u8, PickleError> {
        Ok(self.take(1)?[0])
    }

    fn u16(&mut self) -> Result<u16, PickleError> {
        Ok(u16::from_le_bytes(self.take(2)?.try_into().unwrap()))
    }

    fn u32(&mut self) -> Result<u32, PickleError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap()))
    }

    fn line(&mut self) -> Result<&'a str, PickleError> {
        let rest = &self.bytes[self.pos..];
        let end = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.error("unterminated GLOBAL name"))?;
        let text = std::str::from_utf8(&rest[..end])
            .map_err(|_| self.error("GLOBAL name is not UTF-8"))?;
        self.pos += end + 1;
        Ok(text)
    }

    fn push(&mut self, object: Object) {
        self.arena.push(object);
        self.stack.push(Slot::Obj(self.arena.len() - 1));
    }

    fn pop(&mut self) -> Result<usize, PickleError> {
        match self.stack.pop() {
            Some(Slot::Obj(id)) => Ok(id),
            Some(Slot::Mark) => Err(self.error("found a MARK where an object was expected")),
            None => Err(self.error("stack underflow")),
        }
    }

    fn top(&self) -> Result<usize, PickleError> {
        match self.stack.last() {
            Some(Slot::Obj(id)) => Ok(*id),
            _ => Err(self.error("no object on the stack")),
        }
    }

    fn pop_to_mark(&mut self) -> Result<Vec<usize>, PickleError> {
        let mark = self
            .stack
            .iter()
            .rposition(|s| matches!(s, Slot::Mark))
            .ok_or_else(|| self.error("no MARK"))?;
        let items = self.stack.split_off(mark + 1);
        self.stack.pop();
        Ok(items
            .into_iter()
            .map(|s| match s {
                Slot::Obj(id) => id,
                Slot::Mark => unreachable!("the last mark was found"),
            })
            .collect())
    }

    fn memoize(&mut self, key: u32) -> Result<(), PickleError> {
        let id = self.top()?;
        self.memo.insert(key, id);
        Ok(())
    }

    fn recall(&mut self, key: u32) -> Result<(), PickleError> {
        let id = *self
            .memo
            .get(&key)
            .ok_or_else(|| self.error(format!("memo entry {key} is not defined")))?;
        self.stack.push(Slot::Obj(id));
        Ok(())
    }

    fn string(&self, bytes: &[u8]) -> Result<String, PickleError> {
        String::from_utf8(bytes.to_vec()).map_err(|_| self.error("string is not UTF-8"))
    }

    fn run(&mut self) -> Result<usize, PickleError> {
        loop {
            self.op_start = self.pos;
            let op = self.u8()?;
            match op {
                0x80 => {
                    let proto = self.u8()?;
                    if !(2..=5).contains(&proto) {
                        return Err(self.error(format!("pickle protocol {proto} is not supported (2 to 5 are)")));
                    }
                }
                0x95 => {
                    self.take(8)?;
                }
                b'.' => return self.pop(),
                b'(' => self.stack.push(Slot::Mark),
                b']' => self.push(Object::List(Vec::new())),
                b'}' => self.push(Object::Dict(Vec::new())),
                b')' => self.push(Object::Tuple(Vec::new())),
                b'N' => self.push(Object::Plain(Value::None)),
                0x88 => self.push(Object::Plain(Value::Bool(true))),
                0x89 => self.push(Object::Plain(Value::Bool(false))),
                b'K' => {
                    let v = self.u8()?;
                    self.push(Object::Plain(Value::Int(v.into())))
                }
                b'M' => {
                    let v = self.u16()?;
                    self.push(Object::Plain(Value::Int(v.into())))
                }
                b'J' => {
                    let v = self.u32()? as i32;
                    self.push(Object::Plain(Value::Int(v.into())))
                }
                0x8a => {
                    let n = self.u8()? as usize;
                    if n > 8 {
                        return Err(self.error("integer wider than 64 bits"));
                    }
                    let bytes = self.take(n)?;
                    let mut buf = if bytes.last().is_some_and(|b| b & 0x80 != 0) { [0xff; 8] } else { [0; 8] };
                    buf[..n].copy_from_slice(bytes);
                    self.push(Object::Plain(Value::Int(i64::from_le_bytes(buf))))
                }
                b'G' => {
                    let v = f64::from_be_bytes(self.take(8)?.try_into().unwrap());
                    self.push(Object::Plain(Value::Float(v)))
                }
                b'X' => {
                    let n = self.u32()? as usize;
                    let raw = self.take(n)?;
                    let s = self.string(raw)?;
                    self.push(Object::Plain(Value::Str(s)))
                }
                0x8c => {
                    let n = self.u8()? as usize;
                    let raw = self.take(n)?;
                    let s = self.string(raw)?;
                    self.push(Object::Plain(Value::Str(s)))
                }
                b'C' | b'U' => {
                    let n = self.u8()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.push(Object::Plain(Value::Bytes(b)))
                }
                b'B' | b'T' => {
                    let n = self.u32()? as usize;
                    let b = self.take(n)?.to_vec();
                    self.push(Object::Plain(Value::Bytes(b)))
                }
                0x8e | 0x96 => {
                    let n = u64::from_le_bytes(self.take(8)?.try_into().unwrap());
                    let n = usize::try_from(n).map_err(|_| self.error("byte string too long"))?;
                    let b = self.take(n)?.to_vec();
                    self.push(Object::Plain(Value::Bytes(b)))
                }
                b'q' => {
                    let key = self.u8()?.into();
                    self.memoize(key)?
                }
                b'r' => {
                    let key = self.u32()?;
                    self.memoize(key)?
                }
                0x94 => {
                    let key = self.memo.len() as u32;
                    self.memoize(key)?
                }
                b'h' => {
                    let key = self.u8()?.into();
                    self.recall(key)?
                }
                b'j' => {
                    let key = self.u32()?;
                    self.recall(key)?
                }
                b't' => {
                    let items = self.pop_to_mark()?;
                    self.push(Object::Tuple(items))
                }
                0x85..=0x87 => {
                    let n = (op - 0x84) as usize;
                    let mut items = (0..n).map(|_| self.pop()).collect::<Result<Vec<_>, _>>()?;
                    items.reverse();
                    self.push(Object::Tuple(items))
                }
                b'a' => {
                    let item = self.pop()?;
                    let list = self.top()?;
                    self.list_mut(list)?.push(item);
                }
                b'e' => {
                    let items = self.pop_to_mark()?;
                    let list = self.top()?;
                    self.list_mut(list)?.extend(items);
                }
                b's' => {
                    let (value, key) = (self.pop()?, self.pop()?);
                    let dict = self.top()?;
                    self.dict_mut(dict)?.push((key, value));
                }
                b'u' => {
                    let items = self.pop_to_mark()?;
                    if items.len() % 2 != 0 {
                        return Err(self.error("SETITEMS with an odd number of items"));
                    }
                    let dict = self.top()?;
                    let pairs: Vec<_> = items.chunks(2).map(|kv| (kv[0], kv[1])).collect();
                    self.dict_mut(dict)?.extend(pairs);
                }
                b'c' => {
                    let (module, name) = (self.line()?, self.line()?);
                    let global = self.global(module, name)?;
                    self.push(Object::Global(global))
                }
                0x93 => {
                    let (name, module) = (self.pop()?, self.pop()?);
                    let (module, name) = (self.plain_str(module)?, self.plain_str(name)?);
                    let global = self.global(&module, &name)?;
                    self.push(Object::Global(global))
                }
                b'R' => {
                    let (args, callable) = (self.pop()?, self.pop()?);
                    let object = self.reduce(callable, args)?;
                    self.push(object)
                }
                b'b' => {
                    let state = self.pop()?;
                    let target = self.top()?;
                    self.build(target, state)?;
                }
                0x81 => {
                    let (args, class) = (self.pop()?, self.pop()?);
                    let object = self.new_object(class, args)?;
                    self.push(object)
                }
                b'Q' => {
                    let pid = self.pop()?;
                    let object = self.persistent(pid)?;
                    self.push(object)
                }
                other => {
                    return Err(self.error(format!(
                        "opcode 0x{other:02x} is not part of the subset demonstration files use; refusing the file"
                    )))
                }
            }
        }
    }

    fn global(&self, module: &str, name: &str) -> Result<Global, PickleError> {
        let numpy = match (module, name) {
            ("numpy.core.multiarray" | "numpy._core.multiarray", "_reconstruct") => {
                Some(Global::Reconstruct)
            }
            ("numpy", "ndarray") => Some(Global::NdarrayType),
            ("numpy", "dtype") => Some(Global::DtypeType),
            ("numpy.core.numeric" | "numpy._core.numeric", "_frombuffer") => {
                Some(Global::FromBuffer)
            }
            ("_codecs", "encode") => Some(Global::CodecsEncode),
            _ => None,
        };
        let found = match self.allow {
            Allow::Numpy => numpy,
            Allow::TorchModule => numpy.or_else(|| torch::module_global(module, name)),
            Allow::TorchStorage => torch::storage_global(module, name),
        };
        found.ok_or_else(|| {
            let allowed = match self.allow {
                Allow::Numpy => "only numpy arrays are allowed",
                Allow::TorchModule => {
                    "only numpy arrays and the torch/mjrl names of DAPG's policies are allowed"
                }
                Allow::TorchStorage => "only torch storage types are allowed in a storage",
            };
            self.error(format!("refusing global `{module}.{name}`: {allowed}"))
        })
    }

    fn plain_str(&self, id: usize) -> Result<String, PickleError> {
        match &self.arena[id] {
            Object::Plain(Value::Str(s)) => Ok(s.clone()),
            _ => Err(self.error("expected a string")),
        }
    }

    fn list_mut(&mut self, id: usize) -> Result<&mut Vec<usize>, PickleError> {
        let err = self.error("APPEND to something that is not a list");
        match &mut self.arena[id] {
            Object::List(items) => Ok(items),
            _ => Err(err),
        }
    }

    fn dict_mut(&mut self, id: usize) -> Result<&mut Vec<(usize, usize)>, PickleError> {
        let err = self.error("SETITEM on something that is not a dict");
        match &mut self.arena[id] {
            Object::Dict(items) => Ok(items),
            _ => Err(err),
        }
    }

    fn tuple(&self, id: usize) -> Result<&[usize], PickleError> {
        match &self.arena[id] {
            Object::Tuple(items) => Ok(items),
            _ => Err(self.error("expected a tuple")),
        }
    }

    fn plain(&self, id: usize) -> Option<&Value> {
        match &self.arena[id] {
            Object::Plain(v) => Some(v),
            _ => None,
        }
    }

    fn reduce(&self, callable: usize, args: usize) -> Result<Object, PickleError> {
        let args = self.tuple(args)?;
        match self.arena[callable] {
            Object::Global(Global::Reconstruct) => {
                let is_ndarray = args
                    .first()
                    .is_some_and(|&a| matches!(self.arena[a], Object::Global(Global::NdarrayType)));
                if !is_ndarray {
                    return Err(self.error("_reconstruct of something other than numpy.ndarray"));
                }
                Ok(Object::EmptyArray)
            }
            Object::Global(Global::CodecsEncode) => match (
                args.first().and_then(|&a| self.plain(a)),
                args.get(1).and_then(|&a| self.plain(a)),
            ) {
                (Some(Value::Str(text)), Some(Value::Str(codec)))
                    if codec == "latin1" || codec == "latin-1" =>
                {
                    let bytes = text
                        .chars()
                        .map(|c| u8::try_from(c as u32))
                        .collect::<Result<Vec<u8>, _>>();
                    bytes
                        .map(|b| Object::Plain(Value::Bytes(b)))
                        .map_err(|_| self.error("latin1 text with a character above U+00FF"))
                }
                _ => Err(self.error("_codecs.encode is accepted only as encode(text, 'latin1')")),
            },
            Object::Global(Global::FromBuffer) => {
                if args.len() != 4 {
                    return Err(self.error("_frombuffer takes (buffer, dtype, shape, order)"));
                }
                let order = match self.plain(args[3]) {
                    Some(Value::Str(o)) => o.clone(),
                    _ => return Err(self.error("_frombuffer order is not a string")),
                };
                let array = self.array_from_parts(args[2], args[1], order == "F", args[0])?;
                Ok(Object::Array(array))
            }
            Object::Global(Global::DtypeType) => {
                let descr = match args.first().and_then(|&a| self.plain(a)) {
                    Some(Value::Str(s)) => s.clone(),
                    _ => return Err(self.error("numpy.dtype without a type string")),
                };
                let kind = descr.as_bytes().first().copied().unwrap_or(b'?');
                let size: usize = descr.get(1..).and_then(|s| s.parse().ok()).unwrap_or(0);
                let supported = matches!(
                    (kind, size),
                    (b'f', 4 | 8) | (b'i' | b'u', 1 | 2 | 4 | 8) | (b'b', 1)
                );
                if !supported {
                    return Err(self.error(format!(
                        "numpy dtype `{descr}` is not numeric (f4, f8, i1-i8, u1-u8, b1 are)"
                    )));
                }
                Ok(Object::Dtype(Dtype {
                    kind,
                    size,
                    big_endian: false,
                }))
            }
            Object::Global(Global::Torch(global)) => self.reduce_torch(global, args),
            _ => Err(self.error("REDUCE on an object that is not an allowed callable")),
        }
    }

    fn build_numpy(&mut self, target: usize, state: usize) -> Result<(), PickleError> {
        let fields = self.tuple(state)?.to_vec();
        match self.arena[target] {
            Object::Dtype(_) => {
                let order = match fields.get(1).and_then(|&f| self.plain(f)) {
                    Some(Value::Str(s)) => s.clone(),
                    _ => return Err(self.error("dtype state without a byte order")),
                };
                let Object::Dtype(dtype) = &mut self.arena[target] else {
                    unreachable!()
                };
                dtype.big_endian = order == ">";
                Ok(())
            }
            Object::EmptyArray => {
                let array = self.array_from_state(&fields)?;
                self.arena[target] = Object::Array(array);
                Ok(())
            }
            _ => Err(self.error("BUILD on an object that is not a numpy array or dtype")),
        }
    }

    fn build(&mut self, target: usize, state: usize) -> Result<(), PickleError> {
        match self.arena[target] {
            Object::Instance { state: None, .. } => {
                if !matches!(self.arena[state], Object::Dict(_)) {
                    return Err(self.error("an object's state is not a dict"));
                }
                let Object::Instance { state: slot, .. } = &mut self.arena[target] else {
                    unreachable!()
                };
                *slot = Some(state);
                Ok(())
            }
            Object::Instance { state: Some(_), .. } => {
                Err(self.error("BUILD on an object that already has its state"))
            }
            _ => self.build_numpy(target, state),
        }
    }

    /// numpy's `ndarray.__setstate__((version, shape, dtype, is_fortran, data))`.
    fn array_from_state(&self, fields: &[usize]) -> Result<NdArray, PickleError> {
        if fields.len() != 5 {
            return Err(self.error(format!(
                "array state has {} fields, numpy writes 5",
                fields.len()
            )));
        }
        let fortran = matches!(self.plain(fields[3]), Some(Value::Bool(true)));
        self.array_from_parts(fields[1], fields[2], fortran, fields[4])
    }

    fn array_from_parts(
        &self,
        shape: usize,
        dtype: usize,
        fortran: bool,
        raw: usize,
    ) -> Result<NdArray, PickleError> {
        let shape = self
            .tuple(shape)?
            .iter()
            .map(|&d| match self.plain(d) {
                Some(Value::Int(n)) if *n >= 0 => Ok(*n as usize),
                _ => Err(self.error("array shape entry is not a non-negative int")),
            })
            .collect::<Result<Vec<_>, _>>()?;
        let Object::Dtype(dtype) = &self.arena[dtype] else {
            return Err(self.error("array state without a dtype"));
        };
        let Some(Value::Bytes(raw)) = self.plain(raw) else {
            return Err(self.error("array data is not raw bytes (object arrays are refused)"));
        };
        let needed = shape.iter().try_fold(dtype.size, |n, &d| n.checked_mul(d));
        if needed != Some(raw.len()) {
            return Err(self.error(format!(
                "array of shape {shape:?} and {}-byte items needs {} bytes, found {}",
                dtype.size,
                needed.map_or("more than usize::MAX".to_string(), |n| n.to_string()),
                raw.len()
            )));
        }
        let mut data: Vec<f64> = raw
            .chunks_exact(dtype.size)
            .map(|item| decode(dtype, item))
            .collect();
        if fortran && shape.len() == 2 {
            data = transpose(&data, shape[1], shape[0]);
        } else if fortran && shape.len() > 2 {
            return Err(
                self.error("Fortran-ordered arrays of more than two dimensions are not supported")
            );
        }
        Ok(NdArray { shape, data })
    }

    /// Turns the arena object `id` into an owned value tree.
    fn finish(&self, id: usize, depth: usize) -> Result<Value, PickleError> {
        if depth > 64 {
            return Err(self.error("nesting deeper than 64 levels"));
        }
        let all = |ids: &[usize]| {
            ids.iter()
                .map(|&i| self.finish(i, depth + 1))
                .collect::<Result<Vec<_>, _>>()
        };
        Ok(match &self.arena[id] {
            Object::Plain(v) => v.clone(),
            Object::List(items) => Value::List(all(items)?),
            Object::Tuple(items) => Value::Tuple(all(items)?),
            Object::Dict(items) => Value::Dict(
                items
                    .iter()
                    .map(|&(k, v)| Ok((self.finish(k, depth + 1)?, self.finish(v, depth + 1)?)))
                    .collect::<Result<Vec<_>, PickleError>>()?,
            ),
            Object::Array(array) => Value::Array(array.clone()),
            Object::EmptyArray => return Err(self.error("a numpy array was never given its data")),
            Object::Instance { class, state } => Value::Object {
                class: class.to_string(),
                state: Box::new(match state {
                    Some(state) => self.finish(*state, depth + 1)?,
                    None => Value::Dict(Vec::new()),
                }),
            },
            Object::Global(_) | Object::Dtype(_) => {
                return Err(self.error("a bare numpy type is not data"))
            }
            Object::Storage(_) | Object::StorageRef(_) => {
                return Err(self.error("a bare torch storage is not data"))
            }
        })
    }
}

fn decode(dtype: &Dtype, item: &[u8]) -> f64 {
    let mut buf = [0u8; 8];
    buf[..item.len()].copy_from_slice(item);
    if dtype.big_endian {
        buf[..item.len()].reverse();
    }
    match (dtype.kind, dtype.size) {
        (b'f', 8) => f64::from_le_bytes(buf),
        (b'f', 4) => f32::from_le_bytes(buf[..4].try_into().unwrap()) as f64,
        (b'i', 1) => buf[0] as i8 as f64,
        (b'i', 2) => i16::from_le_bytes(buf[..2].try_into().unwrap()) as f64,
        (b'i', 4) => i32::from_le_bytes(buf[..4].try_into().unwrap()) as f64,
        (b'i', 8) => i64::from_le_bytes(buf) as f64,
        (b'u' | b'b', _) => u64::from_le_bytes(buf) as f64,
        _ => unreachable!("dtype checked when it was made"),
    }
}

/// A column-major `rows x cols` block (given as cols x rows row-major) to row-major.
fn transpose(data: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    let mut out = vec![0.0; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = data[r * cols + c];
        }
    }
    out
}

/// Writes values in the same subset (protocol 3, numpy arrays as float64), so
/// files HiMAQ writes read back here and in Python alike.
///
/// # Panics
/// On a [`Value::Object`] or [`Value::Function`]: those are read from policy
/// files only, and writing them would need the classes they name.
pub fn write(value: &Value, out: &mut Vec<u8>) {
    out.extend([0x80, 3]);
    write_value(value, out);
    out.push(b'.');
}

fn write_str(s: &str, out: &mut Vec<u8>) {
    out.push(b'X');
    out.extend((s.len() as u32).to_le_bytes());
    out.extend(s.as_bytes());
}

fn write_value(value: &Value, out: &mut Vec<u8>) {
    match value {
        Value::None => out.push(b'N'),
        Value::Bool(b) => out.push(if *b { 0x88 } else { 0x89 }),
        Value::Int(n) => {
            out.push(0x8a);
            out.push(8);
            out.extend(n.to_le_bytes());
        }
        Value::Float(f) => {
            out.push(b'G');
            out.extend(f.to_be_bytes());
        }
        Value::Str(s) => write_str(s, out),
        Value::Bytes(b) => {
            out.push(b'B');
            out.extend((b.len() as u32).to_le_bytes());
            out.extend(b);
        }
        Value::List(items) => {
            out.extend([b']', b'(']);
            items.iter().for_each(|v| write_value(v, out));
            out.push(b'e');
        }
        Value::Tuple(items) => {
            out.push(b'(');
            items.iter().for_each(|v| write_value(v, out));
            out.push(b't');
        }
        Value::Dict(items) => {
            out.extend([b'}', b'(']);
            for (k, v) in items {
                write_value(k, out);
                write_value(v, out);
            }
            out.push(b'u');
        }
        Value::Object { class, .. } => panic!("pickle::write cannot write a `{class}` object"),
        Value::Function(name) => panic!("pickle::write cannot write the function `{name}`"),
        Value::Array(array) => {
            // _reconstruct(ndarray, (0,), b'b'), then __setstate__(state)
            out.extend(b"cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\n");
            out.extend([b'K', 0, 0x85, b'C', 1, b'b', 0x87, b'R']);
            out.push(b'(');
            out.extend([b'K', 1]);
            out.push(b'(');
            for &d in &array.shape {
                write_value(&Value::Int(d as i64), out);
            }
            out.push(b't');
            out.extend(b"cnumpy\ndtype\n");
            write_str("f8", out);
            out.extend([b'K', 0, b'K', 1, 0x87, b'R']);
            out.push(b'(');
            out.extend([b'K', 3]);
            write_str("<", out);
            out.extend([b'N', b'N', b'N', b'J']);
            out.extend((-1i32).to_le_bytes());
            out.push(b'J');
            out.extend((-1i32).to_le_bytes());
            out.extend([b'K', 0, b't', b'b']);
            out.push(0x89);
            let mut raw = Vec::with_capacity(array.data.len() * 8);
            array.data.iter().for_each(|v| raw.extend(v.to_le_bytes()));
            write_value(&Value::Bytes(raw), out);
            out.extend([b't', b'b']);
        }
    }
}

#[cfg(test)]
mod tests;

mod torch;
