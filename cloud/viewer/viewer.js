// semlink's live map viewer: lists the runs, follows one run's feed (Server-Sent
// Events: map changes, poses, status) and draws its semantic voxels as shaded cubes
// coloured by class, with the camera trajectory and the current camera. WebGL2, hand
// written (no library to vendor); a 2D canvas fallback where WebGL is unavailable.
'use strict';

const params = new URLSearchParams(location.search);
const token = params.get('token') || '';
const withToken = (path) => path + (token ? (path.includes('?') ? '&' : '?') + 'token=' + encodeURIComponent(token) : '');
const BACKGROUND = [0.106, 0.118, 0.141];

const state = {
  run: null,            // {robot_id, run_id}
  voxels: new Map(),    // "x,y,z,size" (mm) -> [x, y, z, size, class]
  poses: [],            // [t, x, y, z, qx, qy, qz, qw]
  classes: [],          // [{id, name, color}]
  status: null,
  dirty: true,
  fitted: false,
  camera: { yaw: 0.35, pitch: 0.7, dist: 4, target: [0, 0, 0] },
};

// ---- runs list and the chosen run --------------------------------------------
async function loadRuns() {
  let runs = [];
  try {
    const res = await fetch(withToken('/runs'));
    if (!res.ok) throw new Error(res.status + ' ' + (await res.text()));
    runs = await res.json();
  } catch (e) {
    document.getElementById('runs').innerHTML = '<li>cannot list runs: ' + escapeHtml(String(e)) + '</li>';
    return;
  }
  const wanted = params.get('robot') && params.get('run')
    ? { robot_id: params.get('robot'), run_id: Number(params.get('run')) }
    : null;
  const pick = wanted
    || [...runs].reverse().find((r) => r.state === 'live')
    || runs[runs.length - 1]
    || null;
  const ul = document.getElementById('runs');
  ul.innerHTML = runs.length ? '' : '<li>no runs yet</li>';
  for (const r of runs) {
    const li = document.createElement('li');
    const href = '?robot=' + encodeURIComponent(r.robot_id) + '&run=' + r.run_id + (token ? '&token=' + encodeURIComponent(token) : '');
    li.innerHTML = '<a href="' + href + '">' + escapeHtml(r.robot_id) + ' / run ' + r.run_id + '</a> <span class="count">' + r.state + ', ' + r.frames + ' frames</span>';
    if (pick && r.robot_id === pick.robot_id && r.run_id === pick.run_id) li.className = 'current';
    ul.appendChild(li);
  }
  if (pick && (!state.run || state.run.robot_id !== pick.robot_id || state.run.run_id !== pick.run_id)) follow(pick);
  if (!pick) setTimeout(loadRuns, 1000);
}

function follow(run) {
  state.run = run;
  state.voxels.clear();
  state.poses = [];
  state.fitted = false;
  const base = '/runs/' + encodeURIComponent(run.robot_id) + '/' + run.run_id;
  const feed = new EventSource(withToken(base + '/feed'));
  feed.addEventListener('map', (e) => applyMap(JSON.parse(e.data)));
  feed.addEventListener('poses', (e) => {
    const p = JSON.parse(e.data);
    if (p.reset) state.poses = [];
    state.poses.push(...p.poses);
    state.dirty = true;
  });
  feed.addEventListener('status', (e) => showStatus(JSON.parse(e.data)));
}

function applyMap(delta) {
  if (delta.full) state.voxels.clear();
  const s = delta.set;
  for (let i = 0; i + 4 < s.length; i += 5) {
    state.voxels.set(s[i] + ',' + s[i + 1] + ',' + s[i + 2] + ',' + s[i + 3], [s[i], s[i + 1], s[i + 2], s[i + 3], s[i + 4]]);
  }
  const c = delta.clear;
  for (let i = 0; i + 3 < c.length; i += 4) {
    state.voxels.delete(c[i] + ',' + c[i + 1] + ',' + c[i + 2] + ',' + c[i + 3]);
  }
  state.dirty = true;
  showLegend();
}

function showStatus(s) {
  state.status = s;
  if (s.map && state.classes.length === 0) {
    state.classes = s.map.classes;
    showLegend();
  }
  const lag = (v) => (v == null ? '–' : v.toFixed(0) + ' ms');
  document.getElementById('status').textContent =
    s.robot_id + ' / run ' + s.run_id + ' (' + s.state + ')\n' +
    'frames ' + s.frames_received + ', tracked ' + s.frames_tracked + ', lost ' + s.frames_lost + '\n' +
    'segmented ' + s.frames_segmented + ', fused ' + s.frames_fused + '\n' +
    'skipped: segmentation ' + s.skipped.segmentation + ', no pose ' + s.skipped.fusion_no_pose + '\n' +
    'mapping lag p50 ' + lag(s.mapping_lag_ms_p50) + ', p95 ' + lag(s.mapping_lag_ms_p95) + '\n' +
    'voxels ' + state.voxels.size;
  document.body.dataset.voxels = String(state.voxels.size);
}

function showLegend() {
  const counts = new Map();
  for (const v of state.voxels.values()) counts.set(v[4], (counts.get(v[4]) || 0) + 1);
  const ul = document.getElementById('legend');
  ul.innerHTML = '';
  for (const c of state.classes) {
    const li = document.createElement('li');
    li.className = 'legend-item';
    li.dataset.count = String(counts.get(c.id) || 0);
    li.innerHTML = '<span class="swatch" style="background:rgb(' + c.color.join(',') + ')"></span>' +
      '<span class="name">' + escapeHtml(c.name) + '</span><span class="count">' + (counts.get(c.id) || 0) + '</span>';
    ul.appendChild(li);
  }
}

function escapeHtml(s) {
  return s.replace(/[&<>"']/g, (ch) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' }[ch]));
}

function classColor(id) {
  const c = state.classes.find((k) => k.id === id);
  return c ? c.color : [150, 150, 150];
}

// ---- camera --------------------------------------------------------------------
// The localizer's world is the first camera's frame: x right, y down, z forward.
const UP = [0, -1, 0];

function fit() {
  if (state.voxels.size === 0) return;
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  for (const v of state.voxels.values()) {
    for (let k = 0; k < 3; k++) {
      lo[k] = Math.min(lo[k], v[k] / 1000);
      hi[k] = Math.max(hi[k], v[k] / 1000);
    }
  }
  state.camera.target = [0, 1, 2].map((k) => (lo[k] + hi[k]) / 2);
  state.camera.dist = Math.max(1, 1.4 * Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]));
  state.fitted = true;
}

function eye() {
  const c = state.camera;
  // Orbit about the target; yaw about the up axis (world -y), pitch above the floor.
  const x = Math.cos(c.pitch) * Math.sin(c.yaw);
  const z = -Math.cos(c.pitch) * Math.cos(c.yaw);
  const y = -Math.sin(c.pitch);
  return [c.target[0] + c.dist * x, c.target[1] + c.dist * y, c.target[2] + c.dist * z];
}

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// Column-major view-projection matrix.
function viewProjection(aspect) {
  const e = eye();
  const f = norm(sub(state.camera.target, e));
  const s = norm(cross(f, UP));
  const u = cross(s, f);
  const view = [s[0], u[0], -f[0], 0, s[1], u[1], -f[1], 0, s[2], u[2], -f[2], 0, -dot(s, e), -dot(u, e), dot(f, e), 1];
  const near = 0.05, far = 200, t = 1 / Math.tan((50 * Math.PI) / 360);
  const proj = [t / aspect, 0, 0, 0, 0, t, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, (2 * far * near) / (near - far), 0];
  const out = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) out[c * 4 + r] += proj[k * 4 + r] * view[c * 4 + k];
  return out;
}

// Camera frustum lines of the newest pose, in world coordinates.
function cameraLines() {
  const p = state.poses[state.poses.length - 1];
  if (!p) return [];
  const [, tx, ty, tz, qx, qy, qz, qw] = p;
  const rot = (v) => {
    const [x, y, z] = v;
    const ix = qw * x + qy * z - qz * y, iy = qw * y + qz * x - qx * z, iz = qw * z + qx * y - qy * x, iw = -qx * x - qy * y - qz * z;
    return [ix * qw + iw * -qx + iy * -qz - iz * -qy + tx, iy * qw + iw * -qy + iz * -qx - ix * -qz + ty, iz * qw + iw * -qz + ix * -qy - iy * -qx + tz];
  };
  const d = 0.15, w = 0.1, h = 0.075;
  const o = rot([0, 0, 0]);
  const c = [[-w, -h, d], [w, -h, d], [w, h, d], [-w, h, d]].map(rot);
  return [o, c[0], o, c[1], o, c[2], o, c[3], c[0], c[1], c[1], c[2], c[2], c[3], c[3], c[0]];
}

// ---- WebGL2 renderer -------------------------------------------------------------
const canvas = document.getElementById('canvas');
const gl = canvas.getContext('webgl2', { antialias: true, preserveDrawingBuffer: true });
let draw = gl ? webglRenderer(gl) : canvasRenderer(canvas.getContext('2d'));

function webglRenderer(gl) {
  const compile = (type, src) => {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  };
  const program = (vs, fs) => {
    const p = gl.createProgram();
    gl.attachShader(p, compile(gl.VERTEX_SHADER, vs));
    gl.attachShader(p, compile(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(p);
    if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(p));
    return p;
  };
  const cubes = program(`#version 300 es
    layout(location=0) in vec3 corner; layout(location=1) in vec3 normal;
    layout(location=2) in vec4 voxel; layout(location=3) in vec3 color;
    uniform mat4 vp; out vec3 shade;
    void main() {
      gl_Position = vp * vec4(voxel.xyz + corner * voxel.w, 1.0);
      float light = 0.55 + 0.45 * abs(dot(normal, normalize(vec3(0.4, -0.8, 0.3))));
      shade = color * light;
    }`, `#version 300 es
    precision mediump float; in vec3 shade; out vec4 frag;
    void main() { frag = vec4(shade, 1.0); }`);
  const lines = program(`#version 300 es
    layout(location=0) in vec3 pos; uniform mat4 vp;
    void main() { gl_Position = vp * vec4(pos, 1.0); }`, `#version 300 es
    precision mediump float; uniform vec3 color; out vec4 frag;
    void main() { frag = vec4(color, 1.0); }`);
  // A unit cube as 12 triangles, each vertex with its face normal.
  const faces = [[0, 1], [0, -1], [1, 1], [1, -1], [2, 1], [2, -1]];
  const cube = [];
  for (const [axis, sign] of faces) {
    const n = [0, 0, 0]; n[axis] = sign;
    const a = (axis + 1) % 3, b = (axis + 2) % 3;
    const quad = [[-1, -1], [1, -1], [1, 1], [-1, -1], [1, 1], [-1, 1]];
    for (const [u, v] of quad) {
      const p = [0, 0, 0]; p[axis] = sign * 0.5; p[a] = u * 0.5; p[b] = v * 0.5 * sign;
      cube.push(...p, ...n);
    }
  }
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  const cubeBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, cubeBuf);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(cube), gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0); gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 24, 0);
  gl.enableVertexAttribArray(1); gl.vertexAttribPointer(1, 3, gl.FLOAT, false, 24, 12);
  const instBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, instBuf);
  gl.enableVertexAttribArray(2); gl.vertexAttribPointer(2, 4, gl.FLOAT, false, 28, 0); gl.vertexAttribDivisor(2, 1);
  gl.enableVertexAttribArray(3); gl.vertexAttribPointer(3, 3, gl.FLOAT, false, 28, 16); gl.vertexAttribDivisor(3, 1);
  gl.bindVertexArray(null);
  const lineVao = gl.createVertexArray();
  const lineBuf = gl.createBuffer();
  gl.bindVertexArray(lineVao);
  gl.bindBuffer(gl.ARRAY_BUFFER, lineBuf);
  gl.enableVertexAttribArray(0); gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 12, 0);
  gl.bindVertexArray(null);
  let instances = 0;
  return function render(voxelsChanged) {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    gl.viewport(0, 0, w, h);
    gl.clearColor(...BACKGROUND, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    if (voxelsChanged) {
      const data = new Float32Array(state.voxels.size * 7);
      let i = 0;
      for (const v of state.voxels.values()) {
        const col = classColor(v[4]);
        data.set([v[0] / 1000, v[1] / 1000, v[2] / 1000, (v[3] / 1000) * 0.92, col[0] / 255, col[1] / 255, col[2] / 255], i);
        i += 7;
      }
      gl.bindBuffer(gl.ARRAY_BUFFER, instBuf);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.DYNAMIC_DRAW);
      instances = state.voxels.size;
    }
    const vp = viewProjection(w / Math.max(1, h));
    gl.useProgram(cubes);
    gl.uniformMatrix4fv(gl.getUniformLocation(cubes, 'vp'), false, vp);
    gl.bindVertexArray(vao);
    if (instances > 0) gl.drawArraysInstanced(gl.TRIANGLES, 0, 36, instances);
    gl.useProgram(lines);
    gl.uniformMatrix4fv(gl.getUniformLocation(lines, 'vp'), false, vp);
    gl.bindVertexArray(lineVao);
    gl.bindBuffer(gl.ARRAY_BUFFER, lineBuf);
    const path = state.poses.flatMap((p) => [p[1], p[2], p[3]]);
    if (path.length >= 6) {
      gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(path), gl.DYNAMIC_DRAW);
      gl.uniform3f(gl.getUniformLocation(lines, 'color'), 1.0, 0.85, 0.2);
      gl.drawArrays(gl.LINE_STRIP, 0, path.length / 3);
    }
    const cam = cameraLines().flat();
    if (cam.length) {
      gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(cam), gl.DYNAMIC_DRAW);
      gl.uniform3f(gl.getUniformLocation(lines, 'color'), 1, 1, 1);
      gl.drawArrays(gl.LINES, 0, cam.length / 3);
    }
    gl.bindVertexArray(null);
  };
}

// Without WebGL: voxel centres as squares, painter-sorted, same camera.
function canvasRenderer(ctx) {
  return function render() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    ctx.fillStyle = 'rgb(' + BACKGROUND.map((c) => Math.round(c * 255)).join(',') + ')';
    ctx.fillRect(0, 0, w, h);
    const m = viewProjection(w / Math.max(1, h));
    const project = (x, y, z) => {
      const cw = m[3] * x + m[7] * y + m[11] * z + m[15];
      if (cw <= 0) return null;
      return [((m[0] * x + m[4] * y + m[8] * z + m[12]) / cw + 1) * w / 2, (1 - (m[1] * x + m[5] * y + m[9] * z + m[13]) / cw) * h / 2, cw];
    };
    const pts = [];
    for (const v of state.voxels.values()) {
      const p = project(v[0] / 1000, v[1] / 1000, v[2] / 1000);
      if (p) pts.push([p, v]);
    }
    pts.sort((a, b) => b[0][2] - a[0][2]);
    for (const [p, v] of pts) {
      const size = Math.max(1, (v[3] / 1000) * h / p[2]);
      ctx.fillStyle = 'rgb(' + classColor(v[4]).join(',') + ')';
      ctx.fillRect(p[0] - size / 2, p[1] - size / 2, size, size);
    }
  };
}

// ---- interaction and the frame loop ---------------------------------------------------
let drag = null;
canvas.addEventListener('mousedown', (e) => { drag = [e.clientX, e.clientY]; });
window.addEventListener('mouseup', () => { drag = null; });
window.addEventListener('mousemove', (e) => {
  if (!drag) return;
  state.camera.yaw += (e.clientX - drag[0]) * 0.01;
  state.camera.pitch = Math.max(-1.5, Math.min(1.5, state.camera.pitch + (e.clientY - drag[1]) * 0.01));
  drag = [e.clientX, e.clientY];
});
canvas.addEventListener('wheel', (e) => { e.preventDefault(); state.camera.dist *= Math.exp(e.deltaY * 0.001); }, { passive: false });
canvas.addEventListener('dblclick', fit);

function frame() {
  if (!state.fitted && state.voxels.size > 0) fit();
  const changed = state.dirty;
  state.dirty = false;
  try {
    draw(changed);
  } catch (e) {
    console.error('WebGL failed, drawing in 2D:', e);
    const ctx = canvas.getContext('2d');
    draw = ctx ? canvasRenderer(ctx) : () => {};
  }
  requestAnimationFrame(frame);
}

loadRuns();
setInterval(loadRuns, 3000);
requestAnimationFrame(frame);
