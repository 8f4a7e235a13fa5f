//! JSON schemas of the recorded channels: Foxglove's well-known `foxglove.*` schemas (written
//! here field for field after Foxglove's published JSON schemas, restricted to the fields we
//! emit plus the empty primitive arrays) and the project's own `umbrella.*` records.

use serde_json::{Value, json};

fn number() -> Value {
    json!({"type": "number"})
}

fn string() -> Value {
    json!({"type": "string"})
}

fn boolean() -> Value {
    json!({"type": "boolean"})
}

fn array(items: Value) -> Value {
    json!({"type": "array", "items": items})
}

/// An object schema with every property required.
fn object(title: &str, props: &[(&str, Value)]) -> Value {
    let properties: serde_json::Map<String, Value> = props
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let required: Vec<&str> = props.iter().map(|(k, _)| *k).collect();
    json!({"title": title, "type": "object", "properties": properties, "required": required})
}

fn time() -> Value {
    json!({"type": "object", "title": "time", "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}})
}

fn duration() -> Value {
    json!({"type": "object", "title": "duration", "properties": {
        "sec": {"type": "integer"},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}})
}

fn xyz(title: &str) -> Value {
    object(title, &[("x", number()), ("y", number()), ("z", number())])
}

fn quaternion() -> Value {
    object(
        "foxglove.Quaternion",
        &[
            ("x", number()),
            ("y", number()),
            ("z", number()),
            ("w", number()),
        ],
    )
}

fn pose() -> Value {
    object(
        "foxglove.Pose",
        &[
            ("position", xyz("foxglove.Vector3")),
            ("orientation", quaternion()),
        ],
    )
}

fn color() -> Value {
    object(
        "foxglove.Color",
        &[
            ("r", number()),
            ("g", number()),
            ("b", number()),
            ("a", number()),
        ],
    )
}

fn enumeration(title: &str, values: &[(&str, u32)]) -> Value {
    let one_of: Vec<Value> = values
        .iter()
        .map(|(name, v)| json!({"title": name, "const": v}))
        .collect();
    json!({"title": title, "oneOf": one_of})
}

/// `foxglove.PosesInFrame`: an array of poses in one frame (robots or targets per step).
pub fn poses_in_frame() -> Value {
    let mut s = object(
        "foxglove.PosesInFrame",
        &[
            ("timestamp", time()),
            ("frame_id", string()),
            ("poses", array(pose())),
        ],
    );
    s["description"] =
        json!("An array of timestamped poses for an object or reference frame in 3D space");
    s
}

/// `foxglove.Log`: a log message.
pub fn log() -> Value {
    let level = enumeration(
        "foxglove.LogLevel",
        &[
            ("UNKNOWN", 0),
            ("DEBUG", 1),
            ("INFO", 2),
            ("WARNING", 3),
            ("ERROR", 4),
            ("FATAL", 5),
        ],
    );
    object(
        "foxglove.Log",
        &[
            ("timestamp", time()),
            ("level", level),
            ("message", string()),
            ("name", string()),
            ("file", string()),
            ("line", json!({"type": "integer", "minimum": 0})),
        ],
    )
}

/// `foxglove.SceneUpdate`: entities (workspace, obstacles, robots, targets, forecasts) for the
/// 3D panel.
pub fn scene_update() -> Value {
    let cube = object(
        "foxglove.CubePrimitive",
        &[
            ("pose", pose()),
            ("size", xyz("foxglove.Vector3")),
            ("color", color()),
        ],
    );
    let sphere = object(
        "foxglove.SpherePrimitive",
        &[
            ("pose", pose()),
            ("size", xyz("foxglove.Vector3")),
            ("color", color()),
        ],
    );
    let cylinder = object(
        "foxglove.CylinderPrimitive",
        &[
            ("pose", pose()),
            ("size", xyz("foxglove.Vector3")),
            ("bottom_scale", number()),
            ("top_scale", number()),
            ("color", color()),
        ],
    );
    let line = object(
        "foxglove.LinePrimitive",
        &[
            (
                "type",
                enumeration(
                    "foxglove.LineType",
                    &[("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)],
                ),
            ),
            ("pose", pose()),
            ("thickness", number()),
            ("scale_invariant", boolean()),
            ("points", array(xyz("foxglove.Point3"))),
            ("color", color()),
            ("colors", array(color())),
            ("indices", array(json!({"type": "integer", "minimum": 0}))),
        ],
    );
    let text = object(
        "foxglove.TextPrimitive",
        &[
            ("pose", pose()),
            ("billboard", boolean()),
            ("font_size", number()),
            ("scale_invariant", boolean()),
            ("color", color()),
            ("text", string()),
        ],
    );
    let kv = object(
        "foxglove.KeyValuePair",
        &[("key", string()), ("value", string())],
    );
    let unused = |title: &str| array(json!({"title": title, "type": "object"}));
    let entity = object(
        "foxglove.SceneEntity",
        &[
            ("timestamp", time()),
            ("frame_id", string()),
            ("id", string()),
            ("lifetime", duration()),
            ("frame_locked", boolean()),
            ("metadata", array(kv)),
            ("arrows", unused("foxglove.ArrowPrimitive")),
            ("cubes", array(cube)),
            ("spheres", array(sphere)),
            ("cylinders", array(cylinder)),
            ("lines", array(line)),
            ("triangles", unused("foxglove.TriangleListPrimitive")),
            ("texts", array(text)),
            ("models", unused("foxglove.ModelPrimitive")),
        ],
    );
    let deletion = object(
        "foxglove.SceneEntityDeletion",
        &[
            ("timestamp", time()),
            (
                "type",
                enumeration(
                    "foxglove.SceneEntityDeletionType",
                    &[("MATCHING_ID", 0), ("ALL", 1)],
                ),
            ),
            ("id", string()),
        ],
    );
    object(
        "foxglove.SceneUpdate",
        &[("deletions", array(deletion)), ("entities", array(entity))],
    )
}

fn point2() -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2})
}

fn nullable(v: Value) -> Value {
    json!({"oneOf": [v, {"type": "null"}]})
}

/// `umbrella.Observation`: exactly what the link observed at one step (replay feeds these).
pub fn observation() -> Value {
    object(
        "umbrella.Observation",
        &[
            ("time", number()),
            ("step", json!({"type": "integer", "minimum": 0})),
            ("robots", array(nullable(point2()))),
            ("targets", array(nullable(point2()))),
            ("events", array(string())),
            ("failures", array(json!({"type": "integer", "minimum": 0}))),
            (
                "submissions",
                array(object(
                    "umbrella.Submission",
                    &[
                        ("name", string()),
                        ("formula", string()),
                        ("priority", number()),
                    ],
                )),
            ),
            ("cancellations", array(string())),
        ],
    )
}

/// `umbrella.Dispatch`: the command each robot got for the step.
pub fn dispatch() -> Value {
    let kind = json!({"enum": ["idle", "goto", "wait", "perform"]});
    let command = json!({"title": "umbrella.Command", "type": "object",
        "properties": {"robot": string(), "kind": kind,
            "target": nullable(string()), "subtask": nullable(json!({"type": "integer"})),
            "action": nullable(string())},
        "required": ["robot", "kind", "target", "subtask", "action"]});
    object(
        "umbrella.Dispatch",
        &[("time", number()), ("commands", array(command))],
    )
}

/// `umbrella.Event`: one thing the loop decided or saw, tagged by `kind` (released, rejected,
/// replanned with the plan in force, started, completed, failed; holding and resumed around
/// planning failures; target-acquired, target-awaited and target-jumped from tracking).
pub fn event() -> Value {
    json!({"title": "umbrella.Event", "type": "object",
        "properties": {
            "kind": {"enum": ["released", "rejected", "replanned", "started", "completed", "failed",
                "holding", "resumed", "target-acquired", "target-awaited", "target-jumped"]},
            "time": number()},
        "required": ["kind", "time"]})
}

/// `umbrella.Plan`: the plan in force after a replanning, as per-robot sequences.
pub fn plan() -> Value {
    let step = object(
        "umbrella.PlanStep",
        &[
            ("subtask", json!({"type": "integer", "minimum": 0})),
            ("action", string()),
            ("group", array(string())),
        ],
    );
    json!({"title": "umbrella.Plan", "type": "object",
        "properties": {"time": number(), "reason": string(), "adopted": boolean(),
            "robots": {"type": "object", "additionalProperties": array(step)}},
        "required": ["time", "reason", "adopted", "robots"]})
}

/// `umbrella.Forecast`: the forecasts and conformal radii one search used (`null` radius: ∞).
pub fn forecast() -> Value {
    let target = object(
        "umbrella.TargetForecast",
        &[
            ("target", string()),
            ("origin", point2()),
            ("path", array(point2())),
            ("radius", array(nullable(number()))),
            ("max_speed", number()),
        ],
    );
    object(
        "umbrella.Forecast",
        &[("time", number()), ("targets", array(target))],
    )
}

/// `umbrella.RunReport`: the run's final report (written once, at the end).
pub fn run_report() -> Value {
    json!({"title": "umbrella.RunReport", "type": "object",
        "properties": {"scene": string(), "average_makespan": number(), "end_time": number(),
            "subtasks_completed": {"type": "integer"}, "subtasks_total": {"type": "integer"},
            "trace_accepted": boolean()},
        "required": ["scene", "average_makespan", "end_time", "subtasks_completed",
            "subtasks_total", "trace_accepted", "replans", "executed", "completion_times",
            "failures", "coverage"]})
}
