//! Every JSON document the commands print or write follows its schema in `docs/schemas/`:
//! each required field present with its type, nothing undocumented. The field tables of
//! `docs/schemas.md` are generated from the same files, and checked to be current.
//!
//! The checker reads the part of JSON Schema those files use: `type`, `const`, `enum`,
//! `properties`, `required`, `additionalProperties`, `propertyNames`, `items`, `minItems`,
//! `maxItems`, `minimum`, `maximum`, `oneOf` and local `$ref`s. `unit` and `keyName` are
//! this project's annotations, for the tables.

#[path = "support/binary.rs"]
mod binary;
#[path = "support/temp_dir.rs"]
mod temp_dir;

use temp_dir::TempDir;

use std::path::Path;

use serde_json::Value;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn schema(name: &str) -> Value {
    let path = repo().join("docs/schemas").join(name);
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// What is wrong with `value` at `path` under `schema` (whose `$ref`s point into `root`).
fn violations(root: &Value, schema: &Value, value: &Value, path: &str) -> Vec<String> {
    if let Some(r) = schema["$ref"].as_str() {
        let name = r.strip_prefix("#/$defs/").expect("local $ref");
        return violations(root, &root["$defs"][name], value, path);
    }
    let mut out = Vec::new();
    if let Some(branches) = schema["oneOf"].as_array() {
        let passing = branches
            .iter()
            .filter(|b| violations(root, b, value, path).is_empty())
            .count();
        if passing != 1 {
            out.push(format!("{path}: matches {passing} of the oneOf branches"));
        }
    }
    if let Some(c) = schema.get("const") {
        if value != c {
            out.push(format!("{path}: {value} is not {c}"));
        }
    }
    if let Some(options) = schema["enum"].as_array() {
        if !options.contains(value) {
            out.push(format!("{path}: {value} is not one of {options:?}"));
        }
    }
    let types: Vec<&str> = match &schema["type"] {
        Value::String(t) => vec![t.as_str()],
        Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
        _ => vec![],
    };
    let is = |t: &str| match t {
        "object" => value.is_object(),
        "array" => value.is_array(),
        "string" => value.is_string(),
        "number" => value.is_number(),
        "integer" => value.is_u64() || value.is_i64(),
        "boolean" => value.is_boolean(),
        "null" => value.is_null(),
        other => panic!("type {other} in a schema"),
    };
    if !types.is_empty() && !types.iter().any(|t| is(t)) {
        out.push(format!("{path}: {value} is not {}", types.join(" or ")));
        return out;
    }
    if let Some(x) = value.as_f64() {
        if schema["minimum"].as_f64().is_some_and(|m| x < m)
            || schema["maximum"].as_f64().is_some_and(|m| x > m)
        {
            out.push(format!("{path}: {x} out of range"));
        }
    }
    if let Some(object) = value.as_object() {
        let properties = schema["properties"].as_object();
        for key in schema["required"].as_array().into_iter().flatten() {
            let key = key.as_str().expect("required names");
            if !object.contains_key(key) {
                out.push(format!("{path}: required field {key} missing"));
            }
        }
        for (key, v) in object {
            let at = format!("{path}.{key}");
            if schema.get("propertyNames").is_some() {
                out.extend(violations(
                    root,
                    &schema["propertyNames"],
                    &Value::String(key.clone()),
                    &at,
                ));
            }
            match properties.and_then(|p| p.get(key)) {
                Some(s) => out.extend(violations(root, s, v, &at)),
                None => match schema.get("additionalProperties") {
                    Some(Value::Bool(false)) => out.push(format!("{at}: undocumented field")),
                    Some(s) if s.is_object() => out.extend(violations(root, s, v, &at)),
                    _ => {}
                },
            }
        }
    }
    if let Some(items) = value.as_array() {
        let n = items.len() as u64;
        if schema["minItems"].as_u64().is_some_and(|m| n < m)
            || schema["maxItems"].as_u64().is_some_and(|m| n > m)
        {
            out.push(format!("{path}: {n} items"));
        }
        if schema.get("items").is_some() {
            for (i, item) in items.iter().enumerate() {
                out.extend(violations(
                    root,
                    &schema["items"],
                    item,
                    &format!("{path}[{i}]"),
                ));
            }
        }
    }
    out
}

/// Fails, naming every violation, unless `text` is a JSON document of schema file `name`.
fn check(name: &str, text: &str) {
    let root = schema(name);
    let value: Value = serde_json::from_str(text.trim()).unwrap_or_else(|e| panic!("{e}: {text}"));
    let found = violations(&root, &root, &value, "$");
    assert!(found.is_empty(), "{name}:\n{}\n{text}", found.join("\n"));
}

#[test]
fn the_checker_finds_missing_mistyped_and_undocumented_fields() {
    let root = schema("detections-2.json");
    let good = serde_json::json!({"schema": "anchordist.detections/2", "image": "a.png",
        "detections": [{"class": "Car", "score": 0.5, "bbox": [1, 2, 3, 4], "distance": 9.5,
            "distance_sigma": null, "position": [0, 1, 9]}]});
    assert_eq!(violations(&root, &root, &good, "$"), Vec::<String>::new());
    let mut bad = good.clone();
    bad["detections"][0]
        .as_object_mut()
        .unwrap()
        .remove("distance");
    bad["detections"][0]["bbox"] = serde_json::json!([1, 2, 3]);
    bad["detections"][0]["score"] = serde_json::json!("high");
    bad["extra"] = serde_json::json!(1);
    bad["schema"] = serde_json::json!("anchordist.detections/1");
    let found = violations(&root, &root, &bad, "$");
    for wanted in [
        "$.detections[0]: required field distance missing",
        "$.detections[0].bbox: 3 items",
        "$.detections[0].score: \"high\" is not number",
        "$.extra: undocumented field",
        "$.schema: \"anchordist.detections/1\" is not \"anchordist.detections/2\"",
    ] {
        assert!(
            found.iter().any(|f| f == wanted),
            "{wanted} not in {found:?}"
        );
    }
    // Map keys and oneOf.
    let metrics = schema("metrics-2.json");
    let levels = serde_json::json!({"extreme": {}});
    let found = violations(&metrics, &metrics["properties"]["detection"], &levels, "$");
    assert!(found
        .iter()
        .any(|f| f.starts_with("$.extreme: \"extreme\" is not one of")));
    let bench = schema("bench-1.json");
    let neither = serde_json::json!({"schema": "anchordist.bench/1", "kind": "infer"});
    let found = violations(&bench, &bench, &neither, "$");
    assert!(
        found.iter().any(|f| f.contains("0 of the oneOf")),
        "{found:?}"
    );
}

fn run_ok(args: &[&str]) -> String {
    let run = binary::run(args);
    assert!(run.ok(), "anchordist {args:?}:\n{}", run.text());
    run.stdout
}

const MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/models/synth-car-k5-mult0.25-416x128.adw"
);

/// Four synthetic frames (two train, two validation) in `dir/data`.
fn synth(dir: &TempDir) -> String {
    let data = dir.str("data");
    run_ok(&[
        "synth",
        "--out",
        &data,
        "--frames",
        "4",
        "--seed",
        "0",
        "--threads",
        "1",
    ]);
    data
}

#[test]
fn eval_and_train_write_metrics_documents() {
    let dir = TempDir::new("schemas-metrics");
    let data = synth(&dir);
    let out = dir.str("eval");
    let json = run_ok(&[
        "eval",
        "--weights",
        MODEL,
        "--data",
        &data,
        "--json",
        "--out",
        &out,
        "--threads",
        "1",
    ]);
    check("metrics-2.json", &json);
    let v: Value = serde_json::from_str(json.trim()).unwrap();
    assert_eq!(
        v["detection"].as_object().unwrap().len(),
        3,
        "every level: {json}"
    );
    let written = std::fs::read_to_string(dir.path("eval/metrics.json")).unwrap();
    check("metrics-2.json", &written);
    // With the SVR baseline too.
    let svr = dir.str("svr.json");
    run_ok(&[
        "baseline",
        "svr",
        "--data",
        &data,
        "--out",
        &svr,
        "--threads",
        "1",
    ]);
    let json = run_ok(&[
        "eval",
        "--weights",
        MODEL,
        "--data",
        &data,
        "--svr",
        &svr,
        "--json",
        "--out",
        &dir.str("eval-svr"),
        "--threads",
        "1",
    ]);
    check("metrics-2.json", &json);
    let v: Value = serde_json::from_str(json.trim()).unwrap();
    assert!(v["baselines"]["svr"]["rmse"].is_number(), "{json}");
    // The tables name each AP by its definition.
    let table = run_ok(&[
        "eval",
        "--weights",
        MODEL,
        "--data",
        &data,
        "--out",
        &out,
        "--threads",
        "1",
    ]);
    assert!(
        table.contains("| AP all points, IoU 0.5 | AP R40, IoU 0.5 | AP R40, IoU 0.7 |"),
        "{table}"
    );
    let csv = std::fs::read_to_string(dir.path("eval/metrics.csv")).unwrap();
    assert!(
        csv.lines()
            .next()
            .unwrap()
            .ends_with(",ap_all_points_iou50,ap_r40_iou50,ap_r40_iou70"),
        "{csv}"
    );
    // `train`'s last line: a tiny network, one epoch of the two training frames.
    let config = dir.str("model.cfg");
    let anchors = repo().join("models/synth-car-k5-squared-anchors.json");
    run_ok(&[
        "config",
        "--anchors",
        anchors.to_str().unwrap(),
        "--mult",
        "0.125",
        "--width",
        "96",
        "--height",
        "64",
        "--out",
        &config,
    ]);
    let log = run_ok(&[
        "train",
        "--data",
        &data,
        "--config",
        &config,
        "--out",
        &dir.str("run"),
        "--epochs",
        "1",
        "--batch",
        "2",
        "--threads",
        "1",
    ]);
    check("metrics-2.json", log.lines().last().unwrap());
    // Without validation (`--val-frames 0`) it trains and prints no metrics document.
    let log = run_ok(&[
        "train",
        "--data",
        &data,
        "--config",
        &config,
        "--out",
        &dir.str("run-no-val"),
        "--epochs",
        "1",
        "--batch",
        "2",
        "--threads",
        "1",
        "--val-frames",
        "0",
    ]);
    assert!(!log.contains("anchordist.metrics"), "{log}");
    assert!(std::path::Path::new(&dir.str("run-no-val/model.adw")).exists());
    assert!(!std::path::Path::new(&dir.str("run-no-val/val-split.txt")).exists());
}

#[test]
fn detect_prints_a_detections_document_per_image() {
    let dir = TempDir::new("schemas-detect");
    let data = synth(&dir);
    let json = run_ok(&[
        "detect",
        "--weights",
        MODEL,
        "--dir",
        &format!("{data}/training/image_2"),
        "--json",
        "--score-threshold",
        "0.05",
        "--threads",
        "1",
    ]);
    assert_eq!(json.lines().count(), 4, "{json}");
    for line in json.lines() {
        check("detections-2.json", line);
    }
    assert!(
        json.contains("\"class\":\"Car\""),
        "no detection checked: {json}"
    );
}

#[test]
fn bench_prints_bench_documents() {
    let common = [
        "--mult",
        "0.125",
        "--width",
        "96",
        "--height",
        "64",
        "--json",
        "--threads",
        "1",
    ];
    let infer = run_ok(&[&["bench", "infer", "--runs", "1"][..], &common].concat());
    check("bench-1.json", &infer);
    let half = run_ok(
        &[
            &["bench", "infer", "--runs", "1", "--half-weights", "64"][..],
            &common,
        ]
        .concat(),
    );
    check("bench-1.json", &half);
    let train = run_ok(
        &[
            &["bench", "train", "--batch", "1", "--steps", "1"][..],
            &common,
        ]
        .concat(),
    );
    check("bench-1.json", &train);
}

/// A JSON value's type as the tables show it, links to the definitions' tables included.
fn type_name(s: &Value) -> String {
    if let Some(r) = s["$ref"].as_str() {
        let name = r.trim_start_matches("#/$defs/");
        return format!("[{name}](#{name})");
    }
    if let Some(c) = s.get("const") {
        return format!("`{c}`");
    }
    if let Some(branches) = s["oneOf"].as_array() {
        return branches
            .iter()
            .map(type_name)
            .collect::<Vec<_>>()
            .join(" or ");
    }
    let base = match &s["type"] {
        Value::String(t) => t.clone(),
        Value::Array(ts) => ts
            .iter()
            .filter_map(Value::as_str)
            .collect::<Vec<_>>()
            .join(" or "),
        _ => String::new(),
    };
    match base.as_str() {
        "array" => {
            let n = match (s["minItems"].as_u64(), s["maxItems"].as_u64()) {
                (Some(a), Some(b)) if a == b => format!("{a} "),
                _ => String::new(),
            };
            format!("array of {n}{}", type_name(&s["items"]))
        }
        "object" if s.get("additionalProperties").is_some_and(Value::is_object) => {
            let keys = s["propertyNames"]["enum"]
                .as_array()
                .map(|k| {
                    k.iter()
                        .map(|k| format!("`{}`", k.as_str().unwrap()))
                        .collect::<Vec<_>>()
                        .join(", ")
                })
                .unwrap_or_default();
            format!(
                "object: {} ({keys}) to {}",
                s["keyName"].as_str().unwrap_or("key"),
                type_name(&s["additionalProperties"])
            )
        }
        _ => base,
    }
}

/// The table of an object schema's fields.
fn fields_table(s: &Value) -> String {
    let mut t = String::from("| field | type | unit | meaning |\n|---|---|---|---|\n");
    let required: Vec<&str> = s["required"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(Value::as_str)
        .collect();
    for (key, field) in s["properties"].as_object().expect("an object schema") {
        let optional = if required.contains(&key.as_str()) {
            ""
        } else {
            " (optional)"
        };
        t += &format!(
            "| `{key}`{optional} | {} | {} | {} |\n",
            type_name(field),
            field["unit"].as_str().unwrap_or("-"),
            field["description"].as_str().unwrap_or("")
        );
    }
    t
}

/// The markdown `docs/schemas.md` holds between its markers: per schema file, its
/// description, its fields and each definition's.
fn schema_tables() -> String {
    let mut md = String::new();
    for file in ["metrics-2.json", "detections-2.json", "bench-1.json"] {
        let s = schema(file);
        md += &format!(
            "### {}\n\n[`docs/schemas/{file}`](schemas/{file}). {}\n\n",
            s["title"].as_str().unwrap(),
            s["description"].as_str().unwrap()
        );
        if s.get("properties").is_some() {
            md += &fields_table(&s);
            md += "\n";
        }
        for (name, def) in s["$defs"].as_object().into_iter().flatten() {
            md += &format!(
                "<a id=\"{name}\"></a>\n#### {name}\n\n{}\n\n{}\n",
                def["description"].as_str().unwrap_or(""),
                fields_table(def)
            );
        }
    }
    md
}

const BEGIN: &str = "<!-- The tables below are generated from docs/schemas/*.json: ANCHORDIST_BLESS=1 cargo test --release --test schemas tables_are_current -->\n";
const END: &str = "<!-- end of the generated tables -->\n";

#[test]
fn tables_are_current() {
    let path = repo().join("docs/schemas.md");
    let text = std::fs::read_to_string(&path).unwrap();
    let (head, rest) = text.split_once(BEGIN).expect("the begin marker");
    let (_, tail) = rest.split_once(END).expect("the end marker");
    let current = format!("{head}{BEGIN}\n{}{END}{tail}", schema_tables());
    if std::env::var_os("ANCHORDIST_BLESS").is_some() {
        std::fs::write(&path, current).unwrap();
    } else {
        assert!(
            text == current,
            "docs/schemas.md's tables differ from docs/schemas/*.json: regenerate them with \
             ANCHORDIST_BLESS=1 cargo test --release --test schemas tables_are_current"
        );
    }
}
