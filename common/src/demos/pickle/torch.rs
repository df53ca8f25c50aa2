//! The pre-1.6 PyTorch pickles DAPG's policies are: the globals they name, and the
//! legacy `torch.save` stream each tensor's storage is kept in.
//!
//! A policy file is an `mjrl.policies.gaussian_mlp.MLP` whose `model` is an
//! `mjrl.utils.fc_network.FCNetwork` (a `ModuleList` of `Linear`s). Its tensors
//! are `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, ...)`
//! (wrapped in `_rebuild_parameter` for weights), over storages made by
//! `torch.storage._load_from_bytes(b"...")`, whose bytes are a whole legacy
//! `torch.save` stream: five pickles (magic number, protocol version, system info,
//! the storage as a persistent id, the list of storage keys), then per storage its
//! element count and raw little-endian data.
//!
//! Everything here is interpreted, nothing is called: classes become plain
//! objects with their state, `getattr(torch._C._VariableFunctions, "tanh")`
//! becomes the name `torch.tanh`, storages become their numbers.

use super::{Allow, Global, Machine, Object, PickleError, Value};

/// `torch.save`'s legacy magic number, 0x1950a86a20f9469cfc6c, as the 10-byte
/// little-endian LONG1 it is pickled as.
const LEGACY_MAGIC: [u8; 10] = [0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19];
const LEGACY_PROTOCOL_VERSION: i64 = 1001;

/// The classes a policy file may instantiate. They are never constructed: each
/// becomes a [`Value::Object`] holding the state the file gives it.
const CLASSES: [&str; 4] = [
    "mjrl.policies.gaussian_mlp.MLP",
    "mjrl.utils.fc_network.FCNetwork",
    "torch.nn.modules.container.ModuleList",
    "torch.nn.modules.linear.Linear",
];

/// The torch functions `getattr(torch._C._VariableFunctions, name)` may name.
const FUNCTIONS: [&str; 2] = ["tanh", "relu"];

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum TorchGlobal {
    Class(&'static str),
    OrderedDict,
    /// `torch.nn.backends.thnn._get_thnn_function_backend`: an old module's
    /// backend handle, of no use to a reader; read as None.
    ThnnBackend,
    RebuildTensor,
    RebuildParameter,
    LoadFromBytes,
    Getattr,
    VariableFunctions,
    NumpyScalar,
    Storage(StorageKind),
}

/// The element type of a torch storage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum StorageKind {
    Float,
    Double,
    Int,
    Long,
}

impl StorageKind {
    fn item_bytes(self) -> usize {
        match self {
            StorageKind::Float | StorageKind::Int => 4,
            StorageKind::Double | StorageKind::Long => 8,
        }
    }

    fn decode(self, item: &[u8]) -> f64 {
        match self {
            StorageKind::Float => f32::from_le_bytes(item.try_into().unwrap()) as f64,
            StorageKind::Double => f64::from_le_bytes(item.try_into().unwrap()),
            StorageKind::Int => i32::from_le_bytes(item.try_into().unwrap()) as f64,
            StorageKind::Long => i64::from_le_bytes(item.try_into().unwrap()) as f64,
        }
    }
}

/// The persistent id a legacy stream pickles its storage as:
/// `("storage", torch.FloatStorage, key, location, size, view_metadata)`.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct StorageRef {
    key: String,
    kind: StorageKind,
    size: usize,
}

/// The torch and mjrl names a policy file may use, besides numpy's.
pub(super) fn module_global(module: &str, name: &str) -> Option<Global> {
    let path = format!("{module}.{name}");
    let global = match (module, name) {
        _ if CLASSES.contains(&path.as_str()) => {
            TorchGlobal::Class(CLASSES.into_iter().find(|c| *c == path).unwrap())
        }
        ("collections", "OrderedDict") => TorchGlobal::OrderedDict,
        ("torch.nn.backends.thnn", "_get_thnn_function_backend") => TorchGlobal::ThnnBackend,
        ("torch._utils", "_rebuild_tensor_v2") => TorchGlobal::RebuildTensor,
        ("torch._utils", "_rebuild_parameter") => TorchGlobal::RebuildParameter,
        ("torch.storage", "_load_from_bytes") => TorchGlobal::LoadFromBytes,
        ("builtins", "getattr") => TorchGlobal::Getattr,
        ("torch._C", "_VariableFunctions") => TorchGlobal::VariableFunctions,
        ("numpy.core.multiarray" | "numpy._core.multiarray", "scalar") => TorchGlobal::NumpyScalar,
        _ => return None,
    };
    Some(Global::Torch(global))
}

/// The storage types a legacy stream's storage pickle may name.
pub(super) fn storage_global(module: &str, name: &str) -> Option<Global> {
    let kind = match (module, name) {
        ("torch", "FloatStorage") => StorageKind::Float,
        ("torch", "DoubleStorage") => StorageKind::Double,
        ("torch", "IntStorage") => StorageKind::Int,
        ("torch", "LongStorage") => StorageKind::Long,
        _ => return None,
    };
    Some(Global::Torch(TorchGlobal::Storage(kind)))
}

impl Machine<'_> {
    /// NEWOBJ: `cls.__new__(cls, *args)` of an allowed class, with no arguments.
    pub(super) fn new_object(&self, class: usize, args: usize) -> Result<Object, PickleError> {
        let Object::Global(Global::Torch(TorchGlobal::Class(class))) = self.arena[class] else {
            return Err(self.error("NEWOBJ of something that is not an allowed class"));
        };
        if !self.tuple(args)?.is_empty() {
            return Err(self.error(format!("NEWOBJ of `{class}` with arguments")));
        }
        Ok(Object::Instance { class, state: None })
    }

    /// BINPERSID: only a legacy storage stream refers to storages this way.
    pub(super) fn persistent(&self, pid: usize) -> Result<Object, PickleError> {
        if self.allow != Allow::TorchStorage {
            return Err(self.error(
                "a persistent id outside a torch storage stream (only storages are referred to this way)",
            ));
        }
        let fields = self.tuple(pid)?;
        let text = |i: usize| match fields.get(i).and_then(|&f| self.plain(f)) {
            Some(Value::Str(s)) => Some(s.clone()),
            _ => None,
        };
        if fields.len() != 6 || text(0).as_deref() != Some("storage") {
            return Err(self.error(
                "a persistent id that is not (\"storage\", type, key, location, size, view)",
            ));
        }
        let Object::Global(Global::Torch(TorchGlobal::Storage(kind))) = self.arena[fields[1]]
        else {
            return Err(self.error("a storage persistent id without a storage type"));
        };
        let key = text(2).ok_or_else(|| self.error("a storage key that is not a string"))?;
        let size = match self.plain(fields[4]) {
            Some(Value::Int(n)) if *n >= 0 => *n as usize,
            _ => return Err(self.error("a storage size that is not a non-negative int")),
        };
        if !matches!(self.plain(fields[5]), Some(Value::None)) {
            return Err(self.error("storage views are not supported"));
        }
        Ok(Object::StorageRef(StorageRef { key, kind, size }))
    }

    pub(super) fn reduce_torch(
        &self,
        global: TorchGlobal,
        args: &[usize],
    ) -> Result<Object, PickleError> {
        match global {
            TorchGlobal::OrderedDict | TorchGlobal::ThnnBackend if !args.is_empty() => {
                Err(self.error(format!("{global:?}() is accepted only without arguments")))
            }
            TorchGlobal::OrderedDict => Ok(Object::Dict(Vec::new())),
            TorchGlobal::ThnnBackend => Ok(Object::Plain(Value::None)),
            TorchGlobal::LoadFromBytes => match args {
                [bytes] => match self.plain(*bytes) {
                    Some(Value::Bytes(bytes)) => read_legacy_storage(bytes)
                        .map(Object::Storage)
                        .map_err(|inner| self.error(format!("in a torch storage stream, {inner}"))),
                    _ => Err(self.error("_load_from_bytes of something other than bytes")),
                },
                _ => Err(self.error("_load_from_bytes takes one bytes argument")),
            },
            TorchGlobal::RebuildTensor => self.rebuild_tensor(args).map(Object::Array),
            TorchGlobal::RebuildParameter => match args {
                [tensor, _requires_grad, hooks] => {
                    self.no_hooks(*hooks)?;
                    match &self.arena[*tensor] {
                        Object::Array(array) => Ok(Object::Array(array.clone())),
                        _ => Err(self.error("_rebuild_parameter of something other than a tensor")),
                    }
                }
                _ => Err(self.error("_rebuild_parameter takes (tensor, requires_grad, hooks)")),
            },
            TorchGlobal::Getattr => self.torch_function(args),
            TorchGlobal::NumpyScalar => self.numpy_scalar(args),
            TorchGlobal::Class(class) => Err(self.error(format!(
                "REDUCE of the class `{class}` (only NEWOBJ makes objects)"
            ))),
            TorchGlobal::VariableFunctions | TorchGlobal::Storage(_) => {
                Err(self.error("REDUCE on a torch name that is not callable"))
            }
        }
    }

    /// `_rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks[, metadata])`:
    /// the strided view of the storage, gathered into C order.
    fn rebuild_tensor(&self, args: &[usize]) -> Result<super::NdArray, PickleError> {
        if !(6..=7).contains(&args.len()) {
            return Err(self.error(
                "_rebuild_tensor_v2 takes (storage, offset, size, stride, requires_grad, hooks)",
            ));
        }
        let Object::Storage(storage) = &self.arena[args[0]] else {
            return Err(self.error("_rebuild_tensor_v2 of something other than a storage"));
        };
        let offset = match self.plain(args[1]) {
            Some(Value::Int(n)) if *n >= 0 => *n as usize,
            _ => return Err(self.error("a tensor offset that is not a non-negative int")),
        };
        let ints = |id: usize, what: &str| -> Result<Vec<usize>, PickleError> {
            self.tuple(id)?
                .iter()
                .map(|&d| match self.plain(d) {
                    Some(Value::Int(n)) if *n >= 0 => Ok(*n as usize),
                    _ => Err(self.error(format!(
                        "a tensor {what} entry that is not a non-negative int"
                    ))),
                })
                .collect()
        };
        let (shape, stride) = (ints(args[2], "size")?, ints(args[3], "stride")?);
        if shape.len() != stride.len() {
            return Err(self.error("a tensor whose size and stride differ in length"));
        }
        self.no_hooks(args[5])?;
        let out_of_range = || {
            self.error(format!(
                "a tensor of size {shape:?} and stride {stride:?} at offset {offset} reaches past its {}-element storage",
                storage.len()
            ))
        };
        let count = shape
            .iter()
            .try_fold(1usize, |n, &d| n.checked_mul(d))
            .ok_or_else(out_of_range)?;
        // The furthest element the view reaches, in checked arithmetic: sizes
        // and strides come from the file.
        let last = shape
            .iter()
            .zip(&stride)
            .try_fold(offset, |at, (&n, &s)| {
                at.checked_add(n.saturating_sub(1).checked_mul(s)?)
            })
            .ok_or_else(out_of_range)?;
        if count > 0 && last >= storage.len() {
            return Err(out_of_range());
        }
        let mut data = Vec::with_capacity(count);
        let mut index = vec![0usize; shape.len()];
        for _ in 0..count {
            let at = offset + index.iter().zip(&stride).map(|(i, s)| i * s).sum::<usize>();
            data.push(storage[at]);
            for d in (0..shape.len()).rev() {
                index[d] += 1;
                if index[d] < shape[d] {
                    break;
                }
                index[d] = 0;
            }
        }
        Ok(super::NdArray { shape, data })
    }

    /// Backward hooks would be code; only the empty OrderedDict is accepted.
    fn no_hooks(&self, hooks: usize) -> Result<(), PickleError> {
        match &self.arena[hooks] {
            Object::Dict(items) if items.is_empty() => Ok(()),
            _ => Err(self.error("a tensor with backward hooks (only none are accepted)")),
        }
    }

    /// `getattr(torch._C._VariableFunctions, name)` for the activations mjrl uses.
    fn torch_function(&self, args: &[usize]) -> Result<Object, PickleError> {
        let [owner, name] = args else {
            return Err(self.error("getattr takes (object, name)"));
        };
        if !matches!(
            self.arena[*owner],
            Object::Global(Global::Torch(TorchGlobal::VariableFunctions))
        ) {
            return Err(self.error("getattr is accepted only on torch._C._VariableFunctions"));
        }
        match self.plain(*name) {
            Some(Value::Str(name)) if FUNCTIONS.contains(&name.as_str()) => {
                Ok(Object::Plain(Value::Function(format!("torch.{name}"))))
            }
            Some(Value::Str(name)) => Err(self.error(format!(
                "refusing torch function `{name}`: only {} are allowed",
                FUNCTIONS.join(" and ")
            ))),
            _ => Err(self.error("getattr with a name that is not a string")),
        }
    }

    /// `numpy.core.multiarray.scalar(dtype, bytes)`: one numeric value.
    fn numpy_scalar(&self, args: &[usize]) -> Result<Object, PickleError> {
        let [dtype, raw] = args else {
            return Err(self.error("numpy scalar takes (dtype, bytes)"));
        };
        let Object::Dtype(dtype) = &self.arena[*dtype] else {
            return Err(self.error("numpy scalar without a dtype"));
        };
        let Some(Value::Bytes(raw)) = self.plain(*raw) else {
            return Err(self.error("numpy scalar data is not bytes"));
        };
        if raw.len() != dtype.size {
            return Err(self.error(format!(
                "numpy scalar of {}-byte items holds {} bytes",
                dtype.size,
                raw.len()
            )));
        }
        let value = super::decode(dtype, raw);
        Ok(Object::Plain(if dtype.kind == b'f' {
            Value::Float(value)
        } else {
            Value::Int(value as i64)
        }))
    }
}

/// The next whole pickle of a legacy stream, parsed with `allow`, from `*pos`
/// on (which it advances): its value, or the storage it refers to.
fn next_pickle(
    bytes: &[u8],
    pos: &mut usize,
    allow: Allow,
) -> Result<(Value, Option<StorageRef>), PickleError> {
    let start = *pos;
    let mut machine = Machine::new(&bytes[start..], allow);
    let shifted = |e: PickleError| PickleError {
        offset: start + e.offset,
        message: e.message,
    };
    let root = machine.run().map_err(shifted)?;
    *pos = start + machine.pos;
    match &machine.arena[root] {
        Object::StorageRef(storage) => Ok((Value::None, Some(storage.clone()))),
        _ => Ok((machine.finish(root, 0).map_err(shifted)?, None)),
    }
}

/// The numbers of the one storage a legacy `torch.save` stream holds. Errors
/// carry offsets into `bytes`.
fn read_legacy_storage(bytes: &[u8]) -> Result<Vec<f64>, PickleError> {
    let at = |offset: usize, message: String| PickleError { offset, message };
    let magic_pickle = [&[0x80, 0x02, 0x8a, 0x0a][..], &LEGACY_MAGIC, b"."].concat();
    if !bytes.starts_with(&magic_pickle) {
        return Err(at(
            0,
            "it does not start with torch's legacy magic number".into(),
        ));
    }
    let mut pos = magic_pickle.len();
    let (version, _) = next_pickle(bytes, &mut pos, Allow::Numpy)?;
    if version != Value::Int(LEGACY_PROTOCOL_VERSION) {
        return Err(at(
            pos,
            format!("protocol version {version:?}, expected {LEGACY_PROTOCOL_VERSION}"),
        ));
    }
    let (system, _) = next_pickle(bytes, &mut pos, Allow::Numpy)?;
    if system.get("little_endian") != Some(&Value::Bool(true)) {
        return Err(at(
            pos,
            "it was written on a big-endian machine (not supported)".into(),
        ));
    }
    let (_, storage) = next_pickle(bytes, &mut pos, Allow::TorchStorage)?;
    let storage = storage.ok_or_else(|| at(pos, "it does not hold a storage".into()))?;
    let (keys, _) = next_pickle(bytes, &mut pos, Allow::Numpy)?;
    if keys != Value::List(vec![Value::Str(storage.key.clone())]) {
        return Err(at(
            pos,
            format!("its key list {keys:?} is not just the storage's key"),
        ));
    }
    read_storage_data(bytes, pos, &storage)
}

/// A storage's element count (u64 LE) and raw items, which must end the stream.
fn read_storage_data(
    bytes: &[u8],
    pos: usize,
    storage: &StorageRef,
) -> Result<Vec<f64>, PickleError> {
    let at = |offset: usize, message: String| PickleError { offset, message };
    let count = bytes
        .get(pos..pos + 8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
        .ok_or_else(|| at(pos, "truncated before the storage's element count".into()))?;
    if count != storage.size as u64 {
        return Err(at(
            pos,
            format!(
                "the storage holds {count} elements, its id says {}",
                storage.size
            ),
        ));
    }
    let item = storage.kind.item_bytes();
    let data = &bytes[pos + 8..];
    if storage.size.checked_mul(item) != Some(data.len()) {
        return Err(at(
            pos + 8,
            format!(
                "{} elements of {item} bytes need {} bytes, the stream has {}",
                storage.size,
                storage.size.saturating_mul(item),
                data.len()
            ),
        ));
    }
    Ok(data
        .chunks_exact(item)
        .map(|b| storage.kind.decode(b))
        .collect())
}
