use super::*;
use crate::reference;

#[test]
fn written_values_read_back_exactly() {
    let value = Value::List(vec![Value::Dict(vec![
        (
            Value::Str("observations".into()),
            Value::Array(NdArray {
                shape: vec![2, 3],
                data: vec![1.0, -2.5, 3.25, 1e-300, f64::MAX, 0.0],
            }),
        ),
        (Value::Str("n".into()), Value::Int(-7)),
        (Value::Str("x".into()), Value::Float(0.1)),
        (
            Value::Str("flags".into()),
            Value::Tuple(vec![Value::Bool(true), Value::None]),
        ),
    ])]);
    let mut bytes = Vec::new();
    write(&value, &mut bytes);
    assert_eq!(parse(&bytes).unwrap(), value);
}

#[test]
fn code_execution_is_refused() {
    // pickle.dumps of os.system("ls"), protocol 3
    let bytes = b"\x80\x03cos\nsystem\nq\x00X\x02\x00\x00\x00lsq\x01\x85q\x02Rq\x03.";
    let err = parse(bytes).unwrap_err().to_string();
    assert!(err.contains("refusing global `os.system`"), "{err}");
    let bytes = b"\x80\x04\x8c\x08builtins\x94\x8c\x04eval\x94\x93\x94.";
    assert!(parse(bytes)
        .unwrap_err()
        .to_string()
        .contains("builtins.eval"));
}

#[test]
fn unknown_opcodes_and_truncation_are_errors_with_offsets() {
    let err = parse(b"\x80\x03(i__main__\nX\n.").unwrap_err();
    assert_eq!(err.offset, 3);
    assert!(err.message.contains("0x69"), "{err}");
    let err = parse(b"\x80\x03X\xff\x00\x00\x00ab").unwrap_err();
    assert!(err.message.contains("truncated"), "{err}");
    assert!(parse(b"").is_err());
}

#[test]
fn array_size_must_match_its_shape() {
    let mut bytes = Vec::new();
    write(
        &Value::Array(NdArray {
            shape: vec![2, 2],
            data: vec![1.0; 4],
        }),
        &mut bytes,
    );
    // Claim shape (2, 3) instead of (2, 2): find the shape tuple's second K 2.
    let at = bytes
        .windows(5)
        .position(|w| w == [b'(', 0x8a, 8, 2, 0])
        .unwrap();
    let second = at + 1 + 10;
    assert_eq!(bytes[second + 2], 2);
    bytes[second + 2] = 3;
    let err = parse(&bytes).unwrap_err().to_string();
    assert!(err.contains("needs 48 bytes, found 32"), "{err}");
}

/// Files written by Python's own pickle and numpy, in the variations real files
/// come in: protocols 2 to 5, float32 and integer dtypes, big-endian and
/// Fortran-ordered arrays.
#[test]
fn numpy_pickles_from_python_decode_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let script = r#"
import pickle, sys, numpy as np
a = np.arange(12, dtype=np.float64).reshape(3, 4) / 7.0
cases = {
    2: {"a": a, "i": np.array([1, -2, 3], dtype=np.int64), "s": "x"},
    3: {"f": a.astype(np.float32), "u": np.array([255, 0], dtype=np.uint8)},
    4: {"big": a.astype(">f8"), "fortran": np.asfortranarray(a), "b": np.array([True, False])},
    5: {"nested": [{"k": a[:1]}, (1, 2.5, None, True)]},
}
for proto, obj in cases.items():
    with open(f"{sys.argv[1]}/p{proto}.pickle", "wb") as f:
        pickle.dump(obj, f, protocol=proto)
"#;
    let status = reference::python_code(script)
        .arg(dir.path())
        .status()
        .unwrap();
    assert!(status.success());
    let a: Vec<f64> = (0..12).map(|i| i as f64 / 7.0).collect();
    let read =
        |p: u32| parse(&std::fs::read(dir.path().join(format!("p{p}.pickle"))).unwrap()).unwrap();
    let arr = |v: &Value| match v {
        Value::Array(a) => a.clone(),
        other => panic!("not an array: {other:?}"),
    };

    let p2 = read(2);
    assert_eq!(
        arr(p2.get("a").unwrap()),
        NdArray {
            shape: vec![3, 4],
            data: a.clone()
        }
    );
    assert_eq!(arr(p2.get("i").unwrap()).data, vec![1.0, -2.0, 3.0]);
    assert_eq!(p2.get("s"), Some(&Value::Str("x".into())));

    let p3 = read(3);
    let f32s: Vec<f64> = a.iter().map(|v| *v as f32 as f64).collect();
    assert_eq!(arr(p3.get("f").unwrap()).data, f32s);
    assert_eq!(arr(p3.get("u").unwrap()).data, vec![255.0, 0.0]);

    let p4 = read(4);
    assert_eq!(arr(p4.get("big").unwrap()).data, a);
    assert_eq!(
        arr(p4.get("fortran").unwrap()),
        NdArray {
            shape: vec![3, 4],
            data: a.clone()
        }
    );
    assert_eq!(arr(p4.get("b").unwrap()).data, vec![1.0, 0.0]);

    let p5 = read(5);
    let Some(Value::List(nested)) = p5.get("nested") else {
        panic!("{p5:?}")
    };
    assert_eq!(arr(nested[0].get("k").unwrap()).data, a[..4].to_vec());
    assert_eq!(
        nested[1],
        Value::Tuple(vec![
            Value::Int(1),
            Value::Float(2.5),
            Value::None,
            Value::Bool(true)
        ])
    );
}

#[test]
fn python_reads_what_himaq_writes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("w.pickle");
    let value = Value::List(vec![Value::Dict(vec![(
        Value::Str("actions".into()),
        Value::Array(NdArray {
            shape: vec![2, 2],
            data: vec![0.5, -1.5, 2.0, 1e-9],
        }),
    )])]);
    let mut bytes = Vec::new();
    write(&value, &mut bytes);
    std::fs::write(&path, bytes).unwrap();
    let script = "import pickle,sys; d=pickle.load(open(sys.argv[1],'rb')); a=d[0]['actions']; print(a.dtype, a.shape, repr(a.tolist()))";
    let out = reference::python_code(script).arg(&path).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout).trim(),
        "float64 (2, 2) [[0.5, -1.5], [2.0, 1e-09]]"
    );
}

/// Found by reasoning about what fuzzing would hit: a shape whose product
/// overflows is an error naming the shape, never a panic or a wrapped size.
#[test]
fn shapes_past_usize_are_refused() {
    let mut bytes = Vec::new();
    write(
        &Value::Array(NdArray {
            shape: vec![1 << 33, 1 << 33],
            data: Vec::new(),
        }),
        &mut bytes,
    );
    let err = parse(&bytes).unwrap_err().to_string();
    assert!(err.contains("more than usize::MAX bytes"), "{err}");
}
