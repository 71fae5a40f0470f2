//! The SVR baseline's model file reader (`SvrModel::from_json`) on arbitrary bytes: `Ok` or
//! `Err`, never a panic; a model that reads predicts without panicking and writes JSON that
//! reads back.

#![no_main]

use std::path::Path;

use anchordist::boxes::{BBox, ObjectClass};
use anchordist::camera::KITTI_INTRINSICS;
use anchordist::eval::svr::SvrModel;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("svr.json");
    let Ok(model) = SvrModel::from_json(data, path) else {
        return;
    };
    let camera = KITTI_INTRINSICS;
    let bbox = BBox {
        left: 500.0,
        top: 160.0,
        right: 620.0,
        bottom: 240.0,
    };
    let _ = model.depth(&camera, &bbox);
    let _ = model.centre(&camera, &bbox);
    let _ = model.estimates(ObjectClass::Car);
    let json = model.to_json().expect("a model writes");
    SvrModel::from_json(json.as_bytes(), path).expect("a written model reads back");
});
