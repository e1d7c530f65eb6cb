// The WAM-TTT viewer page: renders what the server declares (scene nodes, controls) and
// streams (poses, images, losses, rubric), and sends commands back. Protocol: web/PROTOCOL.md.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/OrbitControls.js';

const VERSION = 1;
// What tests (and curious users, from the console) can read.
const state = window.wamState = {
  connected: false, version: null, model: null, sceneName: null, nodes: 0, poseStep: -1, poseFrames: 0,
  progress: 0, score: null, jobs: [], errors: [], images: { 0: 0, 1: 0, 2: 0 }, losses: [], checklist: [],
};

// ---- 3D scene (MuJoCo is z-up) ----
const host = document.getElementById('scene');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
host.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x303236);
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 50);
camera.up.set(0, 0, 1);
camera.position.set(0.2, -1.6, 1.9);
const orbit = new OrbitControls(camera, renderer.domElement);
orbit.target.set(0, 0, 0.75);
orbit.update();
scene.add(new THREE.HemisphereLight(0xffffff, 0x444444, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.4);
sun.position.set(1, -1, 3);
scene.add(sun);
const grid = new THREE.GridHelper(4, 40, 0x555555, 0x3a3a3a);
grid.rotation.x = Math.PI / 2;
scene.add(grid);
const root = new THREE.Group();
scene.add(root);
const nodes = new Map();   // name → Object3D
const bodies = [];         // body index → Object3D

function resize() {
  const w = host.clientWidth, h = host.clientHeight;
  renderer.setSize(w, h);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
}
window.addEventListener('resize', resize);
resize();
renderer.setAnimationLoop(() => renderer.render(scene, camera));

const quat = (q) => new THREE.Quaternion(q[1], q[2], q[3], q[0]); // MuJoCo (w, x, y, z)

function geometry(n) {
  const [a, b, c] = n.size;
  switch (n.kind) {
    case 'box': return new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
    case 'sphere': return new THREE.SphereGeometry(a, 20, 14);
    case 'ellipsoid': { const g = new THREE.SphereGeometry(1, 20, 14); g.scale(a, b, c); return g; }
    case 'cylinder': { const g = new THREE.CylinderGeometry(a, a, 2 * b, 24); g.rotateX(Math.PI / 2); return g; }
    case 'capsule': { const g = new THREE.CapsuleGeometry(a, 2 * b, 6, 16); g.rotateX(Math.PI / 2); return g; }
    case 'plane': return new THREE.PlaneGeometry(a > 0 ? 2 * a : 6, b > 0 ? 2 * b : 6);
    default: return null;
  }
}

function addNode(n) {
  removeNode(n.name);
  let obj;
  const g = geometry(n);
  if (g) {
    const [r, gr, b, al] = n.color;
    obj = new THREE.Mesh(g, new THREE.MeshStandardMaterial({ color: new THREE.Color(r, gr, b), transparent: al < 1, opacity: al, roughness: 0.7 }));
  } else {
    obj = new THREE.Group();
  }
  obj.name = n.name;
  obj.position.set(...n.pos);
  obj.quaternion.copy(quat(n.quat));
  (nodes.get(n.parent) || root).add(obj);
  nodes.set(n.name, obj);
  const m = /^body\/(\d+)$/.exec(n.name);
  if (m) bodies[+m[1]] = obj;
  state.nodes = nodes.size;
}

function removeNode(name) {
  const o = nodes.get(name);
  if (!o) return;
  o.removeFromParent();
  for (const k of [...nodes.keys()]) if (k === name || k.startsWith(name + '/')) nodes.delete(k);
  state.nodes = nodes.size;
}

// ---- rollout poses, kept for the scrubber ----
const poseLog = [];
const scrub = document.getElementById('scrub');
function applyPoses(buf) {
  const dv = new DataView(buf);
  const step = dv.getUint32(1, true), progress = dv.getFloat32(5, true), n = dv.getUint32(9, true);
  for (let i = 0; i < n; i++) {
    const o = bodies[i];
    if (!o) continue;
    const k = 13 + i * 28;
    const f = (j) => dv.getFloat32(k + 4 * j, true);
    o.position.set(f(0), f(1), f(2));
    o.quaternion.set(f(4), f(5), f(6), f(3));
  }
  return { step, progress };
}
function onPoses(buf) {
  const { step, progress } = applyPoses(buf);
  if (step === 0) poseLog.length = 0;
  poseLog.push(buf);
  scrub.max = String(poseLog.length - 1);
  scrub.value = scrub.max;
  scrub.disabled = poseLog.length < 2;
  state.poseStep = step;
  state.poseFrames += 1;
  setProgress(progress);
}
scrub.addEventListener('input', () => {
  const b = poseLog[+scrub.value];
  if (b) document.getElementById('scrubinfo').textContent = 'step ' + applyPoses(b).step;
});

// ---- images ----
const canvases = { 0: 'camera', 1: 'demo', 2: 'preview' };
const streams = { 0: [], 1: [], 2: [] };
function onImage(buf) {
  const dv = new DataView(buf);
  const stream = dv.getUint8(1), index = dv.getUint32(2, true), w = dv.getUint16(6, true), h = dv.getUint16(8, true);
  const rgb = new Uint8Array(buf, 10);
  const img = new ImageData(w, h);
  for (let i = 0; i < w * h; i++) { img.data[4 * i] = rgb[3 * i]; img.data[4 * i + 1] = rgb[3 * i + 1]; img.data[4 * i + 2] = rgb[3 * i + 2]; img.data[4 * i + 3] = 255; }
  streams[stream][index] = img;
  state.images[stream] += 1;
  if (stream === 0) draw(0, img);
}
function draw(stream, img) {
  const c = document.getElementById(canvases[stream]);
  if (c.width !== img.width) { c.width = img.width; c.height = img.height; }
  c.getContext('2d').putImageData(img, 0, 0);
}
// Demo and preview play together, the demo phase-aligned to the preview (paper §3.2).
let tick = 0;
setInterval(() => {
  const p = streams[2].filter(Boolean), d = streams[1].filter(Boolean);
  if (p.length) { const i = tick % p.length; draw(2, p[i]); if (d.length) draw(1, d[Math.min(d.length - 1, Math.round(i / p.length * d.length))]); }
  else if (d.length) draw(1, d[tick % d.length]);
  tick++;
}, 100);

// ---- panels ----
function setProgress(p) { state.progress = p; document.getElementById('progress').textContent = p.toFixed(2); }
function renderChecklist() {
  const ul = document.getElementById('checklist');
  ul.innerHTML = '';
  for (const m of state.checklist) {
    const li = document.createElement('li');
    li.textContent = `${m.reached_at != null ? '✔' : '○'} ${m.weight.toFixed(2)} ${m.name}` + (m.reached_at != null ? ` (step ${m.reached_at})` : '');
    if (m.reached_at != null) li.className = 'done';
    ul.appendChild(li);
  }
}
function plotLosses() {
  const c = document.getElementById('losses'), g = c.getContext('2d');
  g.clearRect(0, 0, c.width, c.height);
  const L = state.losses;
  if (!L.length) return;
  const steps = Math.max(1, L[0].steps), series = [['total', '#fff'], ['loss_vg', '#6d6'], ['loss_kvm', '#d6d']];
  for (const [k, col] of series) {
    const v = L.map((p) => p[k]), lo = Math.min(...v), hi = Math.max(...v), span = hi - lo || 1;
    g.strokeStyle = col; g.beginPath();
    L.forEach((p, i) => { const x = 10 + (p.step / steps) * (c.width - 20), y = c.height - 10 - ((p[k] - lo) / span) * (c.height - 20); i ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.stroke();
  }
  g.fillStyle = '#aaa'; g.fillText(`total ${L[0].total.toFixed(4)} → ${L[L.length - 1].total.toFixed(4)} (each curve scaled to its range)`, 10, 12);
}
function log(text, error) {
  const d = document.createElement('div');
  d.textContent = text;
  if (error) d.className = 'error';
  const el = document.getElementById('log');
  el.prepend(d);
  while (el.childNodes.length > 30) el.lastChild.remove();
}

// ---- controls, as the server declares them ----
let variants = {};
const values = {};
function buildControls(list) {
  const box = document.getElementById('controls');
  box.innerHTML = '';
  for (const c of list) {
    if (c.kind === 'data') { if (c.id === 'variants') variants = c.value; continue; }
    if (c.kind === 'dropdown') {
      const l = document.createElement('label'); l.textContent = c.label + ' ';
      const s = document.createElement('select'); s.id = 'ctl-' + c.id;
      s.onchange = () => { values[c.id] = s.value; if (c.id === 'task') fillVariants(); };
      l.appendChild(s); box.appendChild(l);
      fill(s, c.options || [], c.value); values[c.id] = c.value;
    } else if (c.kind === 'number') {
      const l = document.createElement('label'); l.textContent = c.label + ' ';
      const i = document.createElement('input'); i.type = 'number'; i.min = 0; i.value = c.value; i.style.width = '4em'; i.id = 'ctl-' + c.id;
      i.onchange = () => { values[c.id] = +i.value; };
      l.appendChild(i); box.appendChild(l); values[c.id] = c.value;
    } else if (c.kind === 'button') {
      const b = document.createElement('button'); b.textContent = c.label; b.id = 'btn-' + c.id;
      b.onclick = () => command(c.id);
      box.appendChild(b);
    }
  }
  fillVariants();
}
function fill(sel, options, value) {
  sel.innerHTML = '';
  for (const o of options) { const e = document.createElement('option'); e.value = e.textContent = o; sel.appendChild(e); }
  sel.value = value;
}
function fillVariants() {
  const s = document.getElementById('ctl-variant');
  if (!s) return;
  fill(s, ['as-shown', ...(variants[values.task] || [])], 'as-shown');
  values.variant = 'as-shown';
}
function command(id) {
  const base = { task: values.task, setting: values.setting, seed: values.seed | 0 };
  const msg = id === 'rollout' ? { type: 'rollout', ...base, variant: values.variant }
    : id === 'preview' ? { type: 'preview', ...base }
    : id === 'adapt' ? { type: 'adapt', task: values.task }
    : { type: 'stop' };
  send(msg);
}

// ---- the connection ----
let sock;
function send(m) { if (sock && sock.readyState === 1) sock.send(JSON.stringify(m)); }
window.wamSend = send;
function connect() {
  const token = new URLSearchParams(location.search).get('token');
  sock = new WebSocket(`ws://${location.host}/ws` + (token ? `?token=${encodeURIComponent(token)}` : ''));
  sock.binaryType = 'arraybuffer';
  const status = document.getElementById('status');
  sock.onopen = () => { state.connected = true; status.textContent = 'connected'; };
  sock.onclose = () => { state.connected = false; status.textContent = 'disconnected — retrying'; setTimeout(connect, 1000); };
  sock.onmessage = (ev) => {
    if (typeof ev.data !== 'string') {
      const kind = new DataView(ev.data).getUint8(0);
      if (kind === 1) onPoses(ev.data); else if (kind === 2) onImage(ev.data);
      return;
    }
    const m = JSON.parse(ev.data);
    switch (m.type) {
      case 'hello':
        if (m.version !== VERSION) { status.textContent = `server speaks protocol ${m.version}, this page ${VERSION}: reload`; sock.onclose = null; sock.close(); return; }
        state.version = m.version; state.model = m.model; buildControls(m.controls);
        status.textContent = `connected · model ${m.model}`; break;
      case 'scene_reset':
        for (const k of [...nodes.keys()]) removeNode(k);
        bodies.length = 0; state.sceneName = m.name; break;
      case 'scene_add': addNode(m.node); break;
      case 'scene_remove': removeNode(m.name); break;
      case 'control_update': break;
      case 'job':
        state.jobs.push(m.job + ':' + m.state);
        log(`${m.job} ${m.state}${m.error ? ': ' + m.error : ''}`, m.state === 'failed');
        if (m.job === 'adapt' && m.state === 'started') { state.losses = []; plotLosses(); }
        if (m.job === 'rollout' && m.state === 'started') { state.score = null; setProgress(0); }
        break;
      case 'adapt_progress': state.losses.push(m); plotLosses(); break;
      case 'checklist': state.checklist = m.milestones; renderChecklist(); break;
      case 'milestone': { const x = state.checklist.find((c) => c.name === m.name); if (x) x.reached_at = m.step; renderChecklist(); setProgress(m.progress); log(`step ${m.step}: ${m.name}`); break; }
      case 'score': state.score = m.progress; setProgress(m.progress); log(`score ${m.progress.toFixed(2)} after ${m.steps} steps`); break;
      case 'stream_reset': streams[m.stream] = []; break;
      case 'memory': log(`memory: ${m.name ?? 'none'}`); break;
      case 'error': state.errors.push(m.message); log(m.message, true); break;
    }
  };
}
connect();
