//! `anchordist config`'s reading of an anchors JSON file: the serde `Anchors` reader, the
//! head of each method (`Method::head`) and the detector configuration built
//! from it must give `Ok` or `Err`, never a panic; a configuration built writes text that
//! reads back.

#![no_main]

use anchordist::anchors::Anchors;
use anchordist::camera::DistanceTo;
use anchordist::config::ModelConfig;
use anchordist::head::method::Method;
use anchordist::head::Box3d;
use anchordist::network::DetectorShape;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(anchors) = serde_json::from_slice::<Anchors>(data) else {
        return;
    };
    let _ = anchors.table(416.0, 128.0);
    for method in Method::ALL {
        let box_3d = (method == Method::Projection3d).then(|| Box3d {
            mean_dimensions: vec![[1.53, 1.63, 3.88]],
        });
        let Ok(head) = method.head(
            &anchors,
            vec!["Car".into()],
            DistanceTo::BottomCentre,
            box_3d,
        ) else {
            continue;
        };
        let shape = DetectorShape {
            width_multiplier: 0.125,
            predictors: head.predictors(),
            classes: head.score_channels(),
            passthrough: false,
            distance_uncertainty: head.distance_uncertainty,
            box_3d: head.box_3d.is_some(),
        };
        if let Ok(config) = ModelConfig::detector(&shape, 416, 128, head) {
            ModelConfig::from_cfg(&config.to_cfg()).expect("a built configuration reads back");
        }
    }
});
