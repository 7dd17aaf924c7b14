// The in-between viewer: plays a `cargo inbetween predict` (or `export-clip`) GLB served by
// `cargo inbetween view`, with the predicted frames and the self-penetration of each copy marked.
//
// The server answers: info.json (the file's name, whether a sidecar exists), clip.glb (the file)
// and clip.view.json (predict's sidecar: per-frame errors and penetration, the proxy cylinders).
// `window.viewer` holds the page's state, for the browser tests and for debugging.
import {
  AnimationMixer,
  Box3,
  Color,
  CylinderGeometry,
  DirectionalLight,
  GridHelper,
  HemisphereLight,
  Mesh,
  MeshStandardMaterial,
  PerspectiveCamera,
  PropertyBinding,
  Quaternion,
  Scene,
  Vector3,
  WebGLRenderer,
} from 'three';
import { GLTFLoader } from 'three/examples/jsm/loaders/GLTFLoader.js';

const COLORS = { truth: 0x8a8a8a, model: 0x2f6fe0, baseline: 0xe08a2f };
const PROXY_COLORS = { truth: 0x404040, model: 0x0b3a99, baseline: 0x99520b };
const UP = new Vector3(0, 1, 0);

const state = {
  status: 'loading',
  frame: 0,
  frames: 0,
  fps: 30,
  playing: true,
  proxies: false,
  errors: [],
  copies: [],
};
window.viewer = state;

const $ = (id) => document.getElementById(id);

function fail(message) {
  state.status = 'error';
  state.errors.push(String(message));
  const box = $('error');
  box.hidden = false;
  box.textContent = state.errors.join('\n');
  $('title').textContent = 'cannot show this file';
}

window.addEventListener("error", (event) => fail(`script error: ${event.message}${event.error && event.error.stack ? `\n${event.error.stack}` : ""}`));
window.addEventListener('unhandledrejection', (event) =>
  fail(event.reason && event.reason.message ? event.reason.message : event.reason),
);

async function fetchOk(url, what) {
  let response;
  try {
    response = await fetch(url, { cache: 'no-store' });
  } catch (err) {
    throw new Error(`${what}: the server did not answer (${err.message}); is \`cargo inbetween view\` still running?`);
  }
  if (!response.ok) {
    const body = (await response.text()).trim();
    throw new Error(`${what}: ${response.status} ${response.statusText}${body ? ` (${body})` : ''}`);
  }
  return response;
}

function parseGltf(buffer, name) {
  return new Promise((resolve, reject) => {
    new GLTFLoader().parse(buffer, '', resolve, (err) =>
      reject(new Error(`${name} is not a glTF file this viewer can read: ${err && err.message ? err.message : err}`)),
    );
  });
}

function checkSidecar(data, name) {
  const problems = [];
  if (data.format !== 1) problems.push(`format ${data.format} (this viewer reads format 1)`);
  if (!Number.isInteger(data.frames) || data.frames < 2) problems.push('frames');
  if (!(data.fps > 0)) problems.push('fps');
  if (!Array.isArray(data.copies)) problems.push('copies');
  else
    for (const copy of data.copies)
      for (const key of ['position_error_cm', 'penetration_cm', 'penetrating'])
        if (!Array.isArray(copy[key]) || copy[key].length !== data.frames) problems.push(`${copy.label}.${key}`);
  if (!Array.isArray(data.proxies)) problems.push('proxies');
  if (problems.length) throw new Error(`${name}: unexpected sidecar (${problems.join(', ')})`);
}

// Finds a copy's joint: `<label>:<joint>` when the GLB holds several copies, `<joint>` alone otherwise
// (three.js sanitises ':' in node names).
function findJoint(root, label, joint) {
  return (
    root.getObjectByName(PropertyBinding.sanitizeNodeName(`${label}:${joint}`)) ||
    root.getObjectByName(PropertyBinding.sanitizeNodeName(joint))
  );
}

function roleOf(label) {
  if (/truth/.test(label)) return 'truth';
  if (/baseline|slerp/.test(label)) return 'baseline';
  return 'model';
}

async function main() {
  const info = await (await fetchOk('info.json', 'the server')).json();
  document.title = `${info.name} - in-between viewer`;
  let data = null;
  if (info.sidecar) {
    data = await (await fetchOk('clip.view.json', info.sidecar_name)).json();
    checkSidecar(data, info.sidecar_name);
  }
  const buffer = await (await fetchOk('clip.glb', info.name)).arrayBuffer();
  const gltf = await parseGltf(buffer, info.name);
  if (!gltf.animations.length) throw new Error(`${info.name} has no animation to play`);

  const canvas = $('scene');
  const renderer = new WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new Scene();
  scene.background = new Color(0xf4f4f2);
  scene.add(new HemisphereLight(0xffffff, 0x8c8c80, 2.2));
  const sun = new DirectionalLight(0xffffff, 1.6);
  sun.position.set(2, 4, 5);
  scene.add(sun);
  scene.add(gltf.scene);

  // The copies: from the sidecar, or the GLB's top-level nodes that are not meshes.
  const copyInfos = data
    ? data.copies
    : gltf.scene.children
        .filter((o) => !o.isMesh && !o.isSkinnedMesh && !/-mesh$/.test(o.name))
        .map((o) => ({ label: o.name, role: roleOf(o.name), summary: null }));
  const copies = copyInfos.map((c) => {
    const root = gltf.scene.getObjectByName(PropertyBinding.sanitizeNodeName(c.label));
    if (!root) throw new Error(`${info.name} has no copy named '${c.label}' (the sidecar does not match the GLB)`);
    const mesh = gltf.scene.getObjectByName(PropertyBinding.sanitizeNodeName(`${c.label}-mesh`));
    if (mesh) {
      mesh.material = new MeshStandardMaterial({ color: COLORS[c.role] ?? COLORS.model, roughness: 0.75 });
      mesh.frustumCulled = false;
    }
    return { ...c, root, bones: [], cylinders: [], marks: [] };
  });

  const clip = gltf.animations[0];
  const fps = data ? data.fps : 30;
  const frames = data ? data.frames : Math.round(clip.duration * fps) + 1;
  state.fps = fps;
  state.frames = frames;
  const mixer = new AnimationMixer(gltf.scene);
  const action = mixer.clipAction(clip);
  action.play();
  const setTime = (t) => {
    action.time = Math.min(Math.max(t, 0), clip.duration);
    mixer.update(0);
    gltf.scene.updateMatrixWorld(true);
  };

  // Proxy cylinders (toggled) and the penetration marks (always shown where a limb penetrates).
  const unit = new CylinderGeometry(1, 1, 1, 20, 1, true);
  const proxies = data ? data.proxies : [];
  for (const copy of copies) {
    const proxyMaterial = new MeshStandardMaterial({
      color: PROXY_COLORS[copy.role] ?? PROXY_COLORS.model,
      transparent: true,
      opacity: 0.45,
      depthWrite: false,
    });
    const markMaterial = new MeshStandardMaterial({ color: 0xe01010, emissive: 0x500000, transparent: true, opacity: 0.55, depthWrite: false });
    for (const p of proxies) {
      const bone = findJoint(copy.root, copy.label, p.joint);
      if (!bone) throw new Error(`${info.name}: copy '${copy.label}' has no joint '${p.joint}' named in the sidecar`);
      const offset = new Vector3(p.end[0] - p.start[0], p.end[1] - p.start[1], p.end[2] - p.start[2]);
      const cylinder = new Mesh(unit, proxyMaterial);
      const mark = new Mesh(unit, markMaterial);
      cylinder.visible = false;
      mark.visible = false;
      cylinder.renderOrder = 2;
      scene.add(cylinder, mark);
      copy.bones.push({ joint: p.joint, bone, offset, radius: p.radius_m });
      copy.cylinders.push(cylinder);
      copy.marks.push(mark);
    }
  }

  const place = (mesh, start, end, radius) => {
    const dir = end.clone().sub(start);
    const length = Math.max(dir.length(), 1e-4);
    mesh.position.copy(start).add(end).multiplyScalar(0.5);
    mesh.quaternion.copy(new Quaternion().setFromUnitVectors(UP, dir.normalize()));
    mesh.scale.set(radius, length, radius);
  };

  // The camera frames every copy over the whole clip (joint positions at every 5th frame).
  const box = new Box3();
  const tmp = new Vector3();
  for (let f = 0; f < frames; f += 5) {
    setTime(f / fps);
    gltf.scene.traverse((o) => {
      if (o.isBone) box.expandByPoint(o.getWorldPosition(tmp));
    });
  }
  box.expandByScalar(0.3);
  // Look at the figures' fronts: the camera goes on the side (+z or -z) the hips face at frame 0.
  setTime(0);
  const facing = new Vector3();
  for (const copy of copies) {
    const hips = copy.root.children[0] ?? copy.root;
    facing.add(new Vector3(0, 0, 1).applyQuaternion(hips.getWorldQuaternion(new Quaternion())));
  }
  const side = facing.z < 0 ? -1 : 1;
  state.cameraSide = side;
  const camera = new PerspectiveCamera(35, 1, 0.05, 100);
  const fit = () => {
    const width = canvas.clientWidth || window.innerWidth;
    const height = canvas.clientHeight || window.innerHeight;
    renderer.setSize(width, height, false);
    camera.aspect = width / height;
    const size = box.getSize(new Vector3());
    const center = box.getCenter(new Vector3());
    const halfV = Math.tan((camera.fov * Math.PI) / 360);
    const distance = Math.max(size.y / 2 / halfV, size.x / 2 / (halfV * camera.aspect)) * 1.3 + size.z / 2;
    camera.position.set(center.x, center.y + size.y * 0.12, center.z + side * distance);
    camera.lookAt(center.x, center.y + size.y * 0.08, center.z);
    camera.updateProjectionMatrix();
  };
  fit();
  window.addEventListener('resize', fit);
  const grid = new GridHelper(10, 20, 0xbbbbbb, 0xdddddd);
  grid.position.y = Math.min(box.min.y + 0.3, 0);
  scene.add(grid);

  // Panel: the summary of each copy over the predicted frames.
  $('title').textContent = data ? `${data.character}: ${data.model}` : info.name;
  $('source').textContent = data
    ? `${data.source}; frames ${data.first_masked}-${data.end_masked - 1} predicted (blue on the timeline), penetration beyond ${data.penetration_threshold_cm} cm in red`
    : 'no sidecar (.view.json) beside this file: no errors or penetration to show';
  const table = $('metrics');
  const summarised = copies.filter((c) => c.summary);
  if (summarised.length) {
    const head = table.insertRow();
    for (const h of ['', 'paper loss', 'position (cm)', 'rotation (deg)', 'penetration (mm)']) {
      const th = document.createElement('th');
      th.textContent = h;
      head.appendChild(th);
    }
    for (const c of summarised) {
      const row = table.insertRow();
      const s = c.summary;
      for (const v of [c.label, s.paper_loss.toFixed(4), s.position_error_cm.toFixed(2), s.rotation_error_deg.toFixed(2), s.penetration_mm == null ? '-' : s.penetration_mm.toFixed(1)])
        row.insertCell().textContent = v;
    }
  }

  // Timeline: the predicted frames, and the frames where the model's copy penetrates the body.
  const cell = (f) => `${(100 * f) / frames}%`;
  if (data) {
    const gap = $('gap');
    gap.style.left = cell(data.first_masked);
    gap.style.width = cell(data.end_masked - data.first_masked);
    const model = copies.find((c) => c.role === 'model') ?? copies[0];
    const pen = $('pen');
    model.penetrating.forEach((limbs, f) => {
      if (!limbs.length) return;
      const tick = document.createElement('div');
      tick.className = 'tick';
      tick.style.left = cell(f);
      tick.style.width = cell(1);
      tick.style.opacity = String(Math.min(1, 0.3 + model.penetration_cm[f] / 4));
      tick.title = `frame ${f}: ${limbs.join(', ')} ${model.penetration_cm[f].toFixed(1)} cm into the body`;
      pen.appendChild(tick);
    });
  } else {
    $('gap').hidden = true;
  }
  const scrub = $('scrub');
  scrub.max = String(frames - 1);

  // Labels over each copy's head.
  const labels = copies.map((c) => {
    const div = document.createElement('div');
    div.className = `label ${c.role}`;
    div.textContent = c.label;
    $('labels').appendChild(div);
    return div;
  });
  const topOf = (copy) => {
    let best = null;
    copy.root.traverse((o) => {
      const p = o.getWorldPosition(new Vector3());
      if (!best || p.y > best.y) best = p;
    });
    return best;
  };
  const hipsOf = (copy) => (copy.root.children[0] ?? copy.root).getWorldPosition(new Vector3());

  let time = 0;
  const show = () => {
    setTime(time);
    const frame = Math.min(frames - 1, Math.max(0, Math.round(time * fps)));
    state.frame = frame;
    $('frame').textContent = `frame ${frame} / ${frames - 1}`;
    if (document.activeElement !== scrub || state.playing) scrub.value = String(frame);
    const start = new Vector3();
    const end = new Vector3();
    const notes = [];
    copies.forEach((copy, ci) => {
      const hot = new Set(copy.penetrating ? copy.penetrating[frame] : []);
      copy.bones.forEach((b, i) => {
        b.bone.getWorldPosition(start);
        end.copy(b.offset);
        b.bone.localToWorld(end);
        place(copy.cylinders[i], start, end, b.radius);
        copy.cylinders[i].visible = state.proxies;
        place(copy.marks[i], start, end, b.radius * 1.08);
        copy.marks[i].visible = hot.has(b.joint);
      });
      if (data) {
        const inGap = frame >= data.first_masked && frame < data.end_masked;
        const err = inGap && copy.role !== 'truth' ? `${copy.position_error_cm[frame].toFixed(1)} cm error, ` : '';
        const pen = copy.penetration_cm[frame];
        const limbs = hot.size ? ` (${[...hot].join(', ')})` : '';
        notes.push(`<span class="${hot.size ? 'hot' : ''}">${copy.label}: ${err}${pen.toFixed(1)} cm penetration${limbs}</span>`);
      }
      const top = topOf(copy).add(new Vector3(0, 0.12, 0)).project(camera);
      const x = ((top.x + 1) / 2) * canvas.clientWidth;
      const y = ((1 - top.y) / 2) * canvas.clientHeight;
      labels[ci].style.left = `${x}px`;
      labels[ci].style.top = `${y}px`;
      const hips = hipsOf(copy).project(camera);
      state.copies[ci] = {
        label: copy.label,
        role: copy.role,
        hips: { x: ((hips.x + 1) / 2) * canvas.clientWidth, y: ((1 - hips.y) / 2) * canvas.clientHeight },
        penetrating: [...hot],
      };
    });
    $('now').innerHTML = notes.join(' · ');
    renderer.render(scene, camera);
  };

  let last = performance.now();
  const loop = (now) => {
    if (state.playing && state.status === 'ready') {
      // rAF's timestamp is the frame's start, which can precede the last performance.now().
      time += Math.max(0, now - last) / 1000;
      if (time > clip.duration) time = 0;
    }
    last = now;
    show();
    requestAnimationFrame(loop);
  };

  const setPlaying = (playing) => {
    state.playing = playing;
    $('play').textContent = playing ? 'Pause' : 'Play';
  };
  $('play').addEventListener('click', () => setPlaying(!state.playing));
  window.addEventListener('keydown', (e) => {
    if (e.code === 'Space') {
      e.preventDefault();
      setPlaying(!state.playing);
    }
  });
  scrub.addEventListener('input', () => {
    setPlaying(false);
    time = Number(scrub.value) / fps;
    show();
  });
  $('proxies').addEventListener('change', (e) => {
    state.proxies = e.target.checked;
    show();
  });
  if (!data) $('proxies').disabled = true;

  show();
  state.status = 'ready';
  requestAnimationFrame(loop);
}

main().catch((err) => fail(err && err.message ? err.message : err));
