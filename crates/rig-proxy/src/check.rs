//! Checks of a glTF document's JSON before the gltf crate reads it: every index in range, every
//! accessor inside its buffer view and every view inside its buffer (with a stride no smaller than
//! the element), a node tree without cycles or shared children, buffer URIs that stay beside the
//! file. The gltf crate assumes much of this and can panic or loop when it does not hold.

use std::path::{Component, Path, PathBuf};

use serde_json::Value;

/// Components of an accessor type.
fn components(kind: &str) -> Option<u64> {
    Some(match kind {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT2" => 4,
        "MAT3" => 9,
        "MAT4" => 16,
        _ => return None,
    })
}

/// Bytes of a component type.
fn component_bytes(code: u64) -> Option<u64> {
    Some(match code {
        5120 | 5121 => 1,
        5122 | 5123 => 2,
        5125 | 5126 => 4,
        _ => return None,
    })
}

fn array<'a>(json: &'a Value, key: &str) -> &'a [Value] {
    json.get(key)
        .and_then(Value::as_array)
        .map(Vec::as_slice)
        .unwrap_or(&[])
}

fn uint(value: &Value, key: &str) -> Option<u64> {
    value.get(key).and_then(Value::as_u64)
}

/// The accessor types and component types a use allows (what the gltf crate's readers assume).
fn allowed(use_: &str) -> Option<(&'static [&'static str], &'static [u64])> {
    const FLOAT: u64 = 5126;
    const UBYTE: u64 = 5121;
    const USHORT: u64 = 5123;
    const UINT: u64 = 5125;
    const BYTE: u64 = 5120;
    const SHORT: u64 = 5122;
    let prefix = use_.split('_').next().unwrap_or(use_);
    Some(match (use_, prefix) {
        ("POSITION" | "NORMAL", _) => (&["VEC3"], &[FLOAT]),
        ("TANGENT", _) => (&["VEC4"], &[FLOAT]),
        (_, "JOINTS") => (&["VEC4"], &[UBYTE, USHORT]),
        (_, "WEIGHTS") => (&["VEC4"], &[FLOAT, UBYTE, USHORT]),
        (_, "TEXCOORD") => (&["VEC2"], &[FLOAT, UBYTE, USHORT]),
        (_, "COLOR") => (&["VEC3", "VEC4"], &[FLOAT, UBYTE, USHORT]),
        ("indices", _) => (&["SCALAR"], &[UBYTE, USHORT, UINT]),
        ("inverseBindMatrices", _) => (&["MAT4"], &[FLOAT]),
        ("input", _) => (&["SCALAR"], &[FLOAT]),
        ("rotation", _) => (&["VEC4"], &[FLOAT, BYTE, UBYTE, SHORT, USHORT]),
        ("translation" | "scale", _) => (&["VEC3"], &[FLOAT]),
        ("weights", _) => (&["SCALAR"], &[FLOAT, BYTE, UBYTE, SHORT, USHORT]),
        _ => return None,
    })
}

/// Whether accessor `index` suits `use_` (out-of-range indices are reported elsewhere).
fn check_use(
    accessors: &[Value],
    index: Option<&Value>,
    use_: &str,
    what: &str,
    out: &mut Vec<String>,
) {
    let (Some(accessor), Some((types, components))) = (
        index
            .and_then(Value::as_u64)
            .and_then(|i| accessors.get(i as usize)),
        allowed(use_),
    ) else {
        return;
    };
    let kind = accessor.get("type").and_then(Value::as_str).unwrap_or("");
    let component = uint(accessor, "componentType").unwrap_or(0);
    if !types.contains(&kind) || !components.contains(&component) {
        out.push(format!(
            "{what} uses an accessor of type {kind} / componentType {component}, which {use_} cannot be"
        ));
    }
}

/// The problems of a document, worded for the user (empty when it is sound). `blob_len` is the
/// binary chunk's length of a `.glb`.
pub(crate) fn problems(json: &Value, blob_len: Option<u64>) -> Vec<String> {
    let mut out = Vec::new();
    let (buffers, views, accessors, nodes) = (
        array(json, "buffers"),
        array(json, "bufferViews"),
        array(json, "accessors"),
        array(json, "nodes"),
    );
    buffer_problems(buffers, blob_len, &mut out);
    view_problems(views, buffers, &mut out);
    accessor_problems(accessors, views, &mut out);
    mesh_problems(json, accessors, &mut out);
    skin_problems(json, accessors, nodes.len(), &mut out);
    animation_problems(json, accessors, nodes.len(), &mut out);
    node_problems(json, nodes, &mut out);
    out
}

/// Reports `value` when it is given and is not an index below `len`.
fn index(value: Option<&Value>, len: usize, what: &str, out: &mut Vec<String>) {
    if let Some(v) = value {
        match v.as_u64() {
            Some(i) if (i as usize) < len => {}
            _ => out.push(format!("{what} refers to {v}, but there are {len}")),
        }
    }
}

/// Buffers longer than the binary chunk.
fn buffer_problems(buffers: &[Value], blob_len: Option<u64>, out: &mut Vec<String>) {
    for (b, buffer) in buffers.iter().enumerate() {
        if buffer.get("uri").is_none() {
            if let (Some(length), Some(blob)) = (uint(buffer, "byteLength"), blob_len) {
                if length > blob {
                    out.push(format!(
                        "buffer {b} declares {length} bytes, the binary chunk has {blob}"
                    ));
                }
            }
        }
    }
}

/// Buffer views: their target, buffer and range.
fn view_problems(views: &[Value], buffers: &[Value], out: &mut Vec<String>) {
    for (v, view) in views.iter().enumerate() {
        if let Some(target) = view.get("target") {
            if !target.as_u64().is_some_and(|t| t == 34962 || t == 34963) {
                out.push(format!("bufferView {v} has the unknown target {target}"));
            }
        }
        index(
            view.get("buffer"),
            buffers.len(),
            &format!("bufferView {v}"),
            out,
        );
        let buffer_len = uint(view, "buffer")
            .and_then(|b| buffers.get(b as usize))
            .and_then(|b| uint(b, "byteLength"));
        let (offset, length) = (
            uint(view, "byteOffset").unwrap_or(0),
            uint(view, "byteLength"),
        );
        match (length, buffer_len) {
            (Some(length), Some(buffer_len)) if offset.saturating_add(length) > buffer_len => out
                .push(format!(
                    "bufferView {v} (bytes {offset}..{}) lies outside its buffer of {buffer_len} bytes",
                    offset.saturating_add(length)
                )),
            (None, _) => out.push(format!("bufferView {v} has no byteLength")),
            _ => {}
        }
    }
}

/// Accessors: their kind, count, view and the bytes they need of it.
fn accessor_problems(accessors: &[Value], views: &[Value], out: &mut Vec<String>) {
    for (a, accessor) in accessors.iter().enumerate() {
        let elem = accessor
            .get("type")
            .and_then(Value::as_str)
            .and_then(components)
            .zip(uint(accessor, "componentType").and_then(component_bytes))
            .map(|(n, b)| n * b);
        let Some(elem) = elem else {
            out.push(format!("accessor {a} has an unknown type or componentType"));
            continue;
        };
        let count = uint(accessor, "count").unwrap_or(0);
        if count > u32::MAX as u64 {
            out.push(format!("accessor {a} has a count of {count}"));
            continue;
        }
        let Some(view_idx) = accessor.get("bufferView") else {
            continue; // all zeros (or sparse): nothing to read out of range
        };
        index(Some(view_idx), views.len(), &format!("accessor {a}"), out);
        let Some(view) = view_idx.as_u64().and_then(|v| views.get(v as usize)) else {
            continue;
        };
        let stride = uint(view, "byteStride").unwrap_or(elem);
        if stride < elem {
            out.push(format!(
                "accessor {a} has elements of {elem} bytes but its bufferView's byteStride is {stride}"
            ));
            continue;
        }
        if count > 0 {
            let need = uint(accessor, "byteOffset")
                .unwrap_or(0)
                .saturating_add(stride.saturating_mul(count - 1))
                .saturating_add(elem);
            if let Some(length) = uint(view, "byteLength") {
                if need > length {
                    out.push(format!(
                        "accessor {a} needs {need} bytes of its bufferView, which has {length}"
                    ));
                }
            }
        }
    }
}

/// Mesh primitives: mode, attributes, indices and morph targets.
fn mesh_problems(json: &Value, accessors: &[Value], out: &mut Vec<String>) {
    for (m, mesh) in array(json, "meshes").iter().enumerate() {
        for (p, primitive) in array(mesh, "primitives").iter().enumerate() {
            let what = format!("mesh {m} primitive {p}");
            if let Some(mode) = primitive.get("mode") {
                if mode.as_u64().is_none_or(|m| m > 6) {
                    out.push(format!("{what} has the unknown mode {mode}"));
                }
            }
            if let Some(attributes) = primitive.get("attributes").and_then(Value::as_object) {
                for (name, value) in attributes {
                    index(
                        Some(value),
                        accessors.len(),
                        &format!("{what} attribute {name}"),
                        out,
                    );
                    let label = format!("{what} attribute {name}");
                    check_use(accessors, Some(value), name, &label, out);
                }
            }
            index(
                primitive.get("indices"),
                accessors.len(),
                &format!("{what} indices"),
                out,
            );
            let label = format!("{what} indices");
            check_use(accessors, primitive.get("indices"), "indices", &label, out);
            for (t, target) in array(primitive, "targets").iter().enumerate() {
                if let Some(target) = target.as_object() {
                    for (name, value) in target {
                        index(
                            Some(value),
                            accessors.len(),
                            &format!("{what} target {t} {name}"),
                            out,
                        );
                    }
                }
            }
        }
    }
}

/// Skins: inverse bind matrices and joints.
fn skin_problems(json: &Value, accessors: &[Value], n_nodes: usize, out: &mut Vec<String>) {
    for (s, skin) in array(json, "skins").iter().enumerate() {
        index(
            skin.get("inverseBindMatrices"),
            accessors.len(),
            &format!("skin {s} inverseBindMatrices"),
            out,
        );
        let ibm = skin.get("inverseBindMatrices");
        let label = format!("skin {s}");
        check_use(accessors, ibm, "inverseBindMatrices", &label, out);
        for joint in array(skin, "joints") {
            index(Some(joint), n_nodes, &format!("skin {s} joint"), out);
        }
    }
}

/// Animations: channels (sampler, target node and path) and samplers (interpolation, accessors).
fn animation_problems(json: &Value, accessors: &[Value], n_nodes: usize, out: &mut Vec<String>) {
    for (n, animation) in array(json, "animations").iter().enumerate() {
        let samplers = array(animation, "samplers").len();
        for (k, channel) in array(animation, "channels").iter().enumerate() {
            let what = format!("animation {n} channel {k}");
            index(
                channel.get("sampler"),
                samplers,
                &format!("{what} sampler"),
                out,
            );
            match channel.get("target").and_then(|t| t.get("node")) {
                Some(node) => index(Some(node), n_nodes, &format!("{what} target node"), out),
                None => out.push(format!("{what} has no target node")),
            }
            let path = channel
                .get("target")
                .and_then(|t| t.get("path"))
                .and_then(Value::as_str)
                .unwrap_or("");
            if !["translation", "rotation", "scale", "weights"].contains(&path) {
                out.push(format!("{what} targets the unknown path '{path}'"));
            }
            let sampler = channel
                .get("sampler")
                .and_then(Value::as_u64)
                .and_then(|i| array(animation, "samplers").get(i as usize));
            if let Some(sampler) = sampler {
                let (input, output) = (sampler.get("input"), sampler.get("output"));
                check_use(accessors, input, "input", &format!("{what} input"), out);
                check_use(accessors, output, path, &format!("{what} output"), out);
            }
        }
        for (k, sampler) in array(animation, "samplers").iter().enumerate() {
            if let Some(interpolation) = sampler.get("interpolation") {
                let known = interpolation
                    .as_str()
                    .is_some_and(|i| ["LINEAR", "STEP", "CUBICSPLINE"].contains(&i));
                if !known {
                    out.push(format!(
                        "animation {n} sampler {k} has the unknown interpolation {interpolation}"
                    ));
                }
            }
            index(
                sampler.get("input"),
                accessors.len(),
                &format!("animation {n} sampler {k} input"),
                out,
            );
            index(
                sampler.get("output"),
                accessors.len(),
                &format!("animation {n} sampler {k} output"),
                out,
            );
        }
    }
}

/// The node tree: meshes and skins in range, children in range, one parent each, no cycles.
fn node_problems(json: &Value, nodes: &[Value], out: &mut Vec<String>) {
    // The node tree: children in range, one parent each, no cycles.
    let mut parent: Vec<Option<usize>> = vec![None; nodes.len()];
    for (n, node) in nodes.iter().enumerate() {
        index(
            node.get("mesh"),
            array(json, "meshes").len(),
            &format!("node {n} mesh"),
            out,
        );
        index(
            node.get("skin"),
            array(json, "skins").len(),
            &format!("node {n} skin"),
            out,
        );
        for child in array(node, "children") {
            match child.as_u64().map(|c| c as usize) {
                Some(c) if c < nodes.len() => {
                    if let Some(other) = parent[c] {
                        out.push(format!(
                            "node {c} is a child of both node {other} and node {n}"
                        ));
                    } else {
                        parent[c] = Some(n);
                    }
                }
                _ => out.push(format!(
                    "node {n} has a child {child}, but there are {} nodes",
                    nodes.len()
                )),
            }
        }
    }
    // Walking up from every node reaches a root in at most `nodes.len()` steps unless there is a
    // cycle; each node is visited once overall (the state of a finished walk is remembered).
    let mut state = vec![0u8; nodes.len()]; // 0 unseen, 1 on the current walk, 2 reaches a root
    'walks: for start in 0..nodes.len() {
        let mut walk = Vec::new();
        let mut current = Some(start);
        while let Some(n) = current {
            match state[n] {
                2 => break,
                1 => {
                    out.push(format!("the node hierarchy has a cycle through node {n}"));
                    break 'walks;
                }
                _ => {
                    state[n] = 1;
                    walk.push(n);
                    current = parent[n];
                }
            }
        }
        for n in walk {
            state[n] = 2;
        }
    }
}

/// The file a buffer URI names, when it stays beside the glTF file: a relative path of plain
/// components (no `..`, no absolute path, no scheme), to a regular file.
pub(crate) fn buffer_file(gltf_path: &Path, uri: &str) -> Result<PathBuf, String> {
    let relative = Path::new(uri);
    let plain = relative
        .components()
        .all(|c| matches!(c, Component::Normal(_)));
    if uri.contains(':') || !plain {
        return Err(format!(
            "buffer URI '{uri}' does not name a file beside the glTF file (only relative paths without '..')"
        ));
    }
    let folder = gltf_path.parent().unwrap_or(Path::new("."));
    // Every step below the glTF's folder must be a real folder or file: a symbolic link (to the
    // file or to a folder on the way) could lead anywhere, /etc/passwd included.
    let mut step = folder.to_path_buf();
    for component in relative.components() {
        step.push(component);
        if let Ok(meta) = std::fs::symlink_metadata(&step) {
            if meta.file_type().is_symlink() {
                return Err(format!(
                    "buffer URI '{uri}' goes through the symbolic link {}: external buffers must be \
                     plain files beside the glTF file (copy the file there)",
                    step.display()
                ));
            }
        }
    }
    let file = folder.join(relative);
    match std::fs::metadata(&file) {
        Ok(meta) if meta.is_file() => Ok(file),
        Ok(_) => Err(format!("buffer URI '{uri}' is not a regular file")),
        Err(e) => Err(format!("cannot read its buffer {}: {e}", file.display())),
    }
}

/// Refuses a sparse accessor whose indices do not fit it: each index below the accessor's count
/// and strictly increasing (as glTF requires), the indices inside their buffer view. A reader
/// would otherwise drop or misplace the values silently.
pub(crate) fn sparse_problems(document: &gltf::Document, buffers: &[Vec<u8>]) -> Option<String> {
    use gltf::accessor::sparse::IndexType;
    for accessor in document.accessors() {
        let Some(sparse) = accessor.sparse() else {
            continue;
        };
        let a = accessor.index();
        if sparse.count() > accessor.count() {
            return Some(format!(
                "sparse accessor {a} replaces {} values of its {}",
                sparse.count(),
                accessor.count()
            ));
        }
        let indices = sparse.indices();
        let view = indices.view();
        let width = match indices.index_type() {
            IndexType::U8 => 1,
            IndexType::U16 => 2,
            IndexType::U32 => 4,
        };
        let Some(data) = buffers.get(view.buffer().index()) else {
            return Some(format!(
                "sparse accessor {a}: its indices' buffer is missing"
            ));
        };
        let start = view.offset().saturating_add(indices.offset());
        let end = start.saturating_add(width * sparse.count());
        if end > view.offset().saturating_add(view.length()) || end > data.len() {
            return Some(format!(
                "sparse accessor {a}: its {} indices run past their bufferView",
                sparse.count()
            ));
        }
        let mut previous: Option<u64> = None;
        for chunk in data[start..end].chunks_exact(width) {
            let index = chunk
                .iter()
                .rev()
                .fold(0u64, |value, &byte| (value << 8) | byte as u64);
            if index >= accessor.count() as u64 || previous.is_some_and(|p| index <= p) {
                return Some(format!(
                    "sparse accessor {a} has the index {index}: indices must increase and stay \
                     below its count {}",
                    accessor.count()
                ));
            }
            previous = Some(index);
        }
    }
    None
}
