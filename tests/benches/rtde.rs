//! Criterion benchmarks of the RTDE codec: decoding a full data package of ur-rtde's default
//! receive recipe (37 fields, what the simulator sends 500 times a second to such a client),
//! decoding cellguard's own output recipe into a `Sample`, and encoding cellguard's input package.
//! Figures go to `docs/benchmarks.md` ("Robot link").

use std::hint::black_box;

use cellguard::protocol::rtde::{
    self, RtdeType, ServerMessage, UR_RTDE_DEFAULT_RECIPE, Value, encode_input_data,
    encode_output_data,
};
use cellguard::tasks::robot::{InputValues, OUTPUT_RECIPE};
use criterion::{Criterion, criterion_group, criterion_main};

fn package(names: &[&str]) -> (Vec<RtdeType>, Vec<u8>) {
    let types: Vec<RtdeType> = names
        .iter()
        .map(|n| rtde::output_type(n).expect("known field"))
        .collect();
    let values: Vec<Value> = types
        .iter()
        .enumerate()
        .map(|(i, t)| match Value::zero(*t).expect("data type") {
            Value::Double(_) => Value::Double(i as f64 * 0.1),
            Value::Vector6d(_) => Value::Vector6d([0.1, -1.5, 1.5, -1.5, -1.5, i as f64]),
            other => other,
        })
        .collect();
    let mut bytes = Vec::new();
    encode_output_data(2, 1, &values, &mut bytes).expect("encodes");
    (types, bytes)
}

fn bench(c: &mut Criterion) {
    let (types, bytes) = package(UR_RTDE_DEFAULT_RECIPE);
    c.bench_function("rtde_decode_default_recipe_package", |b| {
        b.iter(|| {
            let (frame, _) = rtde::decode_frame(black_box(&bytes)).unwrap().unwrap();
            let ServerMessage::Data { payload, .. } = ServerMessage::decode(frame, 2).unwrap()
            else {
                unreachable!()
            };
            black_box(rtde::decode_values(&types, &payload).unwrap())
        })
    });
    let (types, bytes) = package(OUTPUT_RECIPE);
    c.bench_function("rtde_decode_cellguard_recipe_package", |b| {
        b.iter(|| {
            let (frame, _) = rtde::decode_frame(black_box(&bytes)).unwrap().unwrap();
            let ServerMessage::Data { payload, .. } = ServerMessage::decode(frame, 2).unwrap()
            else {
                unreachable!()
            };
            black_box(rtde::decode_values(&types, &payload).unwrap())
        })
    });
    let inputs = InputValues {
        slider: Some(0.35),
        heartbeat: 1234,
        digital: Some((1, 1)),
    };
    let mut out = Vec::with_capacity(64);
    c.bench_function("rtde_encode_input_package", |b| {
        b.iter(|| {
            out.clear();
            encode_input_data(4, &black_box(inputs).values(), &mut out).unwrap();
            black_box(out.len())
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
