/* usdfacekey review page: plain WebGL2, no library, no network.
 * Data: #review-manifest (JSON) describes chunks of #review-data (base64), see review/viewer.py.
 * API for scripts and tests: window.review (setWeight, setWeights, clear, select, setView,
 * showHeatmap, setPanes, setLayout, project, state). Ready: window.__reviewReady and
 * <html data-review-ready="1">; errors: #review-errors and <html data-review-errors="N">. */
(function () {
  'use strict';
  var root = document.documentElement;
  var errors = [];
  function report(msg) {
    errors.push(String(msg));
    var box = document.getElementById('review-errors');
    if (box) { box.textContent = errors.join('\n'); box.hidden = false; }
    root.setAttribute('data-review-errors', String(errors.length));
  }
  window.addEventListener('error', function (e) { report('error: ' + (e.message || e)); });
  window.addEventListener('unhandledrejection', function (e) { report('unhandled rejection: ' + e.reason); });
  var consoleError = console.error.bind(console);
  console.error = function () {
    var parts = Array.prototype.map.call(arguments, String);
    report(parts.join(' '));
    consoleError.apply(null, arguments);
  };

  var VIEWS = {
    front: { yaw: 0, pitch: 0 },
    side: { yaw: -Math.PI / 2, pitch: 0 },            // the character's left profile (+x)
    threequarter: { yaw: -0.62, pitch: 0.12 }
  };
  var $ = function (id) { return document.getElementById(id); };
  var el = function (tag, cls, text) {
    var e = document.createElement(tag);
    if (cls) e.className = cls;
    if (text !== undefined) e.textContent = text;
    return e;
  };

  function decodeBase64(text) {
    text = text.trim();
    if (typeof Uint8Array.fromBase64 === 'function') return Uint8Array.fromBase64(text);
    var bin = atob(text), n = bin.length, out = new Uint8Array(n);
    for (var i = 0; i < n; i++) out[i] = bin.charCodeAt(i);
    return out;
  }

  var manifest = JSON.parse($('review-manifest').textContent);
  var bytes = decodeBase64($('review-data').textContent);
  var KINDS = { float32: Float32Array, uint32: Uint32Array, int16: Int16Array, uint8: Uint8Array };
  function typed(ref) {
    var C = KINDS[ref[0]];
    return new C(bytes.buffer, bytes.byteOffset + ref[1], ref[2]);
  }

  // ---------------------------------------------------------------- data
  var meshes = {};
  Object.keys(manifest.meshes).forEach(function (key) {
    var m = manifest.meshes[key];
    meshes[key] = { key: key, n: m.n, m: m.m, rest: typed(m.points), tris: typed(m.triangles),
                    center: m.center, radius: m.radius || 1, half: m.half || [1, 1, 1] };
  });
  var panes = manifest.panes;
  var paneByKey = {};
  panes.forEach(function (p) { paneByKey[p.key] = p; p.cache = {}; });
  var shapeInfo = {};
  manifest.shapes.forEach(function (s) { shapeInfo[s.name] = s; });

  function shapeData(pane, name) {
    if (!(name in pane.shapes)) return null;
    if (pane.cache[name]) return pane.cache[name];
    var s = pane.shapes[name], n = meshes[pane.mesh].n;
    var mask = typed(s.mask), idx = new Uint32Array(s.count), k = 0;
    for (var i = 0; i < n; i++) if (mask[i >> 3] & (1 << (i & 7))) idx[k++] = i;
    var subs = [{ w: 0, off: null }];
    s.subs.forEach(function (sub) {
      var q = typed(sub.q), off = new Float32Array(q.length);
      for (var j = 0; j < q.length; j++) off[j] = q[j] * sub.scale;
      subs.push({ w: sub.w, name: sub.name, off: off });
    });
    subs.sort(function (a, b) { return a.w - b.w; });
    pane.cache[name] = { idx: idx, subs: subs };
    return pane.cache[name];
  }

  // UsdSkel's inbetween rule: piecewise linear in the weight between 0, the inbetweens and 1.
  function addShape(P, s, w) {
    var subs = s.subs, i = 0;
    while (i < subs.length - 2 && w > subs[i + 1].w) i++;
    var a = subs[i], b = subs[i + 1];
    var t = b.w === a.w ? 1 : (w - a.w) / (b.w - a.w);
    var idx = s.idx, ao = a.off, bo = b.off;
    for (var k = 0; k < idx.length; k++) {
      var p = 3 * idx[k];
      for (var c = 0; c < 3; c++) {
        var va = ao ? ao[3 * k + c] : 0;
        P[p + c] += va + t * (bo[3 * k + c] - va);
      }
    }
  }

  function deformed(pane) {
    var key = weightsKey();
    if (pane.deformedKey === key) return pane.deformedPoints;
    var mesh = meshes[pane.mesh], P = new Float32Array(mesh.rest);
    state.weights.forEach(function (w, name) {
      if (w <= 0) return;
      var s = shapeData(pane, name);
      if (s) addShape(P, s, Math.min(w, 1));
    });
    pane.deformedKey = key;
    pane.deformedPoints = P;
    pane.normals = null;
    return P;
  }

  function normals(pane) {
    var P = deformed(pane);
    if (pane.normals) return pane.normals;
    var mesh = meshes[pane.mesh], T = mesh.tris, N = new Float32Array(P.length);
    for (var t = 0; t < T.length; t += 3) {
      var a = 3 * T[t], b = 3 * T[t + 1], c = 3 * T[t + 2];
      var ux = P[b] - P[a], uy = P[b + 1] - P[a + 1], uz = P[b + 2] - P[a + 2];
      var vx = P[c] - P[a], vy = P[c + 1] - P[a + 1], vz = P[c + 2] - P[a + 2];
      var nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
      N[a] += nx; N[a + 1] += ny; N[a + 2] += nz;
      N[b] += nx; N[b + 1] += ny; N[b + 2] += nz;
      N[c] += nx; N[c + 1] += ny; N[c + 2] += nz;
    }
    for (var i = 0; i < N.length; i += 3) {
      var l = Math.hypot(N[i], N[i + 1], N[i + 2]) || 1;
      N[i] /= l; N[i + 1] /= l; N[i + 2] /= l;
    }
    pane.normals = N;
    return N;
  }

  // ---------------------------------------------------------------- state
  var state = {
    weights: new Map(), selected: null, yaw: 0, pitch: 0, zoom: 1, panX: 0, panY: 0,
    heat: false, heatRef: null, heatMax: null, layout: 'side', current: panes[0] ? panes[0].key : null,
    visible: panes.map(function (p) { return p.key; }), probe: null, version: 0
  };
  function weightsKey() {
    var parts = [];
    state.weights.forEach(function (w, n) { if (w > 0) parts.push(n + '=' + w); });
    return parts.sort().join('&');
  }
  function heatRefs() {
    var refs = [{ key: 'neutral', label: 'neutral (displacement)' }];
    panes.forEach(function (p) {
      if (p.mesh === (panes[0] && panes[0].mesh)) refs.push({ key: p.key, label: p.label + ' (' + p.kind + ')' });
    });
    return refs;
  }
  (function defaultRef() {
    var truth = panes.filter(function (p) { return p.kind === 'truth'; })[0];
    var cmp = panes.filter(function (p) { return p.kind === 'compare'; })[0];
    state.heatRef = truth ? truth.key : cmp ? cmp.key : 'neutral';
  })();

  function heatValues(pane) {
    // per-vertex distance (mm) to the reference, or null when the pane gets no heat map
    var ref = state.heatRef;
    if (ref === pane.key) return null;
    var P = deformed(pane), mesh = meshes[pane.mesh], V = new Float32Array(mesh.n);
    var Q;
    if (ref === 'neutral') Q = mesh.rest;
    else {
      var rp = paneByKey[ref];
      if (!rp || rp.mesh !== pane.mesh) return null;
      Q = deformed(rp);
    }
    for (var i = 0; i < mesh.n; i++) {
      V[i] = Math.hypot(P[3 * i] - Q[3 * i], P[3 * i + 1] - Q[3 * i + 1], P[3 * i + 2] - Q[3 * i + 2]);
    }
    return V;
  }
  function niceCeil(x) {
    if (!(x > 0)) return 0.1;
    var e = Math.pow(10, Math.floor(Math.log10(x)));
    var steps = [1, 2, 2.5, 5, 10];
    for (var i = 0; i < steps.length; i++) if (steps[i] * e >= x * (1 - 1e-9)) return steps[i] * e;
    return 10 * e;
  }

  // ---------------------------------------------------------------- WebGL2
  var canvas = $('gl');
  var gl = null;
  try {
    gl = canvas.getContext('webgl2', { antialias: true, preserveDrawingBuffer: true });
  } catch (e) { gl = null; }

  var VS = '#version 300 es\n' +
    'in vec3 aPos; in vec3 aNrm; in float aVal;\n' +
    'uniform mat4 uView; uniform mat4 uProj;\n' +
    'out vec3 vNrm; out float vVal; out vec3 vPos;\n' +
    'void main() { vec4 p = uView * vec4(aPos, 1.0); vPos = p.xyz; vNrm = mat3(uView) * aNrm;\n' +
    '  vVal = aVal; gl_Position = uProj * p; }\n';
  var FS = '#version 300 es\nprecision highp float;\n' +
    'in vec3 vNrm; in float vVal; in vec3 vPos;\n' +
    'uniform int uHeat; uniform float uHeatMax; uniform vec3 uColors[16]; uniform int uBins;\n' +
    'out vec4 outColor;\n' +
    'void main() {\n' +
    '  vec3 n = normalize(vNrm); if (!gl_FrontFacing) n = -n;\n' +
    '  vec3 v = normalize(-vPos);\n' +
    '  vec3 l1 = normalize(vec3(-0.45, 0.55, 0.75)); vec3 l2 = normalize(vec3(0.7, 0.05, 0.45));\n' +
    '  float d = 0.72 * max(dot(n, l1), 0.0) + 0.28 * max(dot(n, l2), 0.0);\n' +
    '  if (uHeat == 1) {\n' +
    '    int b = int(clamp(floor(vVal / uHeatMax * float(uBins)), 0.0, float(uBins - 1)));\n' +
    '    outColor = vec4(uColors[b] * (0.55 + 0.45 * d), 1.0);\n' +
    '  } else {\n' +
    '    vec3 base = vec3(0.80, 0.72, 0.66);\n' +
    '    float s = pow(max(dot(n, normalize(l1 + v)), 0.0), 36.0) * 0.18;\n' +
    '    vec3 c = base * (0.22 + 0.78 * d) + vec3(s);\n' +
    '    if (!gl_FrontFacing) c *= vec3(0.55, 0.42, 0.42);\n' +
    '    outColor = vec4(c, 1.0);\n' +
    '  }\n' +
    '}\n';

  var prog, loc = {}, heatColors;
  function compile(type, src) {
    var s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error('shader: ' + gl.getShaderInfoLog(s));
    return s;
  }
  function setupGL() {
    prog = gl.createProgram();
    gl.attachShader(prog, compile(gl.VERTEX_SHADER, VS));
    gl.attachShader(prog, compile(gl.FRAGMENT_SHADER, FS));
    gl.bindAttribLocation(prog, 0, 'aPos');
    gl.bindAttribLocation(prog, 1, 'aNrm');
    gl.bindAttribLocation(prog, 2, 'aVal');
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error('link: ' + gl.getProgramInfoLog(prog));
    ['uView', 'uProj', 'uHeat', 'uHeatMax', 'uColors', 'uBins'].forEach(function (u) {
      loc[u] = gl.getUniformLocation(prog, u);
    });
    heatColors = manifest.heatColors.map(function (hex) {
      return [1, 3, 5].map(function (i) { return parseInt(hex.substr(i, 2), 16) / 255; });
    });
    Object.keys(meshes).forEach(function (key) {
      var m = meshes[key];
      m.ibo = gl.createBuffer();
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, m.ibo);
      gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, m.tris, gl.STATIC_DRAW);
    });
    panes.forEach(function (p) {
      var m = meshes[p.mesh];
      p.vao = gl.createVertexArray();
      gl.bindVertexArray(p.vao);
      p.buffers = [0, 1, 2].map(function (slot) {
        var b = gl.createBuffer();
        gl.bindBuffer(gl.ARRAY_BUFFER, b);
        gl.bufferData(gl.ARRAY_BUFFER, (slot === 2 ? 4 : 12) * m.n, gl.DYNAMIC_DRAW);
        gl.enableVertexAttribArray(slot);
        gl.vertexAttribPointer(slot, slot === 2 ? 1 : 3, gl.FLOAT, false, 0, 0);
        return b;
      });
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, m.ibo);
      gl.bindVertexArray(null);
    });
    gl.enable(gl.DEPTH_TEST);
    gl.enable(gl.SCISSOR_TEST);
  }

  function mat4mul(a, b) {
    var o = new Float32Array(16);
    for (var c = 0; c < 4; c++) for (var r = 0; r < 4; r++) {
      var s = 0;
      for (var k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      o[c * 4 + r] = s;
    }
    return o;
  }
  var HALF_FOV = 0.5 * 26 * Math.PI / 180;
  function viewMatrix(mesh, aspect) {
    // the mesh's bounding box fits the pane at zoom 1 (from any yaw)
    var r = mesh.radius, c = mesh.center, h = mesh.half, across = Math.max(h[0], h[2]);
    var dist = (1.1 * Math.max(across / (aspect || 1), h[1]) / Math.tan(HALF_FOV) + across) / state.zoom;
    var cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
    // column-major: T(pan, -dist) * Rx(pitch) * Ry(yaw) * T(-center)
    var ry = new Float32Array([cy, 0, -sy, 0, 0, 1, 0, 0, sy, 0, cy, 0, 0, 0, 0, 1]);
    var rx = new Float32Array([1, 0, 0, 0, 0, cp, sp, 0, 0, -sp, cp, 0, 0, 0, 0, 1]);
    var tc = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, -c[0], -c[1], -c[2], 1]);
    var tv = new Float32Array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, state.panX * r, state.panY * r, -dist, 1]);
    return { m: mat4mul(tv, mat4mul(rx, mat4mul(ry, tc))), dist: dist, r: r };
  }
  function projMatrix(aspect, dist, r) {
    var f = 1 / Math.tan(HALF_FOV);
    var near = Math.max(dist - 2.5 * r, dist * 0.02), far = dist + 2.5 * r;
    return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) / (near - far), -1,
                             0, 0, 2 * far * near / (near - far), 0]);
  }

  function shownPanes() {
    if (state.layout === 'toggle') {
      var p = paneByKey[state.current] || panes[0];
      return p ? [p] : [];
    }
    return panes.filter(function (p) { return state.visible.indexOf(p.key) >= 0; });
  }
  function paneRects() {
    var shown = shownPanes(), W = canvas.clientWidth, H = canvas.clientHeight, k = Math.max(shown.length, 1);
    return shown.map(function (p, i) {
      var x0 = Math.round(i * W / k), x1 = Math.round((i + 1) * W / k);
      return { pane: p, x: x0, y: 0, w: x1 - x0, h: H };
    });
  }

  var lastHeat = {};
  function render() {
    var dpr = window.devicePixelRatio || 1;
    var W = Math.max(1, Math.round(canvas.clientWidth * dpr)), H = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== W || canvas.height !== H) { canvas.width = W; canvas.height = H; }
    gl.disable(gl.SCISSOR_TEST);
    gl.viewport(0, 0, W, H);
    gl.clearColor(0.114, 0.125, 0.145, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.SCISSOR_TEST);
    gl.useProgram(prog);
    var rects = paneRects();
    var values = {}, peak = 0;
    if (state.heat) {
      rects.forEach(function (r) {
        var v = heatValues(r.pane);
        values[r.pane.key] = v;
        if (v) { var mx = 0; for (var i = 0; i < v.length; i++) if (v[i] > mx) mx = v[i]; r.pane.heatPeak = mx; peak = Math.max(peak, mx); }
      });
    }
    var hmax = state.heatMax > 0 ? state.heatMax : niceCeil(peak);
    lastHeat = { max: hmax, peak: peak };
    var flat = new Float32Array(3 * 16);
    heatColors.forEach(function (c, i) { flat.set(c, 3 * i); });
    gl.uniform3fv(loc.uColors, flat);
    gl.uniform1i(loc.uBins, heatColors.length);
    gl.uniform1f(loc.uHeatMax, hmax);
    rects.forEach(function (r) {
      var p = r.pane, mesh = meshes[p.mesh];
      var x = Math.round(r.x * dpr), w = Math.round(r.w * dpr), h = Math.round(r.h * dpr);
      gl.viewport(x, 0, w, h);
      gl.scissor(x, 0, w, h);
      gl.clearColor(0.114, 0.125, 0.145, 1);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      var vm = viewMatrix(mesh, w / Math.max(h, 1));
      gl.uniformMatrix4fv(loc.uView, false, vm.m);
      gl.uniformMatrix4fv(loc.uProj, false, projMatrix(w / Math.max(h, 1), vm.dist, vm.r));
      gl.bindVertexArray(p.vao);
      gl.bindBuffer(gl.ARRAY_BUFFER, p.buffers[0]);
      gl.bufferSubData(gl.ARRAY_BUFFER, 0, deformed(p));
      gl.bindBuffer(gl.ARRAY_BUFFER, p.buffers[1]);
      gl.bufferSubData(gl.ARRAY_BUFFER, 0, normals(p));
      var v = values[p.key];
      gl.bindBuffer(gl.ARRAY_BUFFER, p.buffers[2]);
      gl.bufferSubData(gl.ARRAY_BUFFER, 0, v || new Float32Array(mesh.n));
      gl.uniform1i(loc.uHeat, state.heat && v ? 1 : 0);
      gl.drawElements(gl.TRIANGLES, mesh.tris.length, gl.UNSIGNED_INT, 0);
    });
    gl.bindVertexArray(null);
    var err = gl.getError();
    if (err !== gl.NO_ERROR) report('WebGL error ' + err);
    drawLabels(rects, values);
    drawLegend();
    writeProbe(rects);
    state.version++;
    root.setAttribute('data-review-version', String(state.version));
  }
  var pending = false;
  function requestRender() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(function () { pending = false; safe(render); });
  }
  function safe(fn) { try { fn(); } catch (e) { report((e && e.stack) || e); } }

  // Screen position (CSS px, page coordinates) of a point of a pane, deformed.
  function project(paneKey, index) {
    var rect = paneRects().filter(function (r) { return r.pane.key === paneKey; })[0];
    if (!rect) return null;
    var p = rect.pane, mesh = meshes[p.mesh], P = deformed(p);
    if (index < 0 || index >= mesh.n) return null;
    var vm = viewMatrix(mesh, rect.w / Math.max(rect.h, 1)), pm = projMatrix(rect.w / Math.max(rect.h, 1), vm.dist, vm.r);
    var m = mat4mul(pm, vm.m), x = P[3 * index], y = P[3 * index + 1], z = P[3 * index + 2];
    var cx = m[0] * x + m[4] * y + m[8] * z + m[12], cy = m[1] * x + m[5] * y + m[9] * z + m[13];
    var cw = m[3] * x + m[7] * y + m[11] * z + m[15];
    var box = canvas.getBoundingClientRect();
    return [box.left + rect.x + (cx / cw + 1) / 2 * rect.w, box.top + (1 - cy / cw) / 2 * rect.h];
  }
  function writeProbe(rects) {
    var out = { panes: rects.map(function (r) {
      var box = canvas.getBoundingClientRect();
      return { key: r.pane.key, x: box.left + r.x, y: box.top + r.y, w: r.w, h: r.h };
    }) };
    if (state.probe) {
      out.points = {};
      rects.forEach(function (r) {
        out.points[r.pane.key] = state.probe.map(function (i) { return project(r.pane.key, i); });
      });
    }
    out.heat = lastHeat;
    out.heatShown = state.heat;
    root.setAttribute('data-review-layout', JSON.stringify(out));
  }

  // ---------------------------------------------------------------- UI
  function fmt(x, d) { return (Math.round(x * Math.pow(10, d)) / Math.pow(10, d)).toString(); }

  function drawLabels(rects, values) {
    var box = $('labels');
    box.textContent = '';
    var active = [];
    state.weights.forEach(function (w, n) { if (w > 0) active.push(n); });
    rects.forEach(function (r) {
      var p = r.pane, lab = el('div', 'label');
      lab.style.left = (r.x + 4) + 'px';
      lab.style.maxWidth = Math.max(40, r.w - 20) + 'px';
      lab.title = p.label + ' (' + p.kind + ')';
      lab.appendChild(document.createTextNode(p.label + ' '));
      var sub = p.kind;
      var missing = active.filter(function (n) { return !(n in p.shapes); });
      if (missing.length) sub += ' \u00b7 no ' + missing.join(', ');
      if (state.heat) {
        if (values[p.key]) sub += ' \u00b7 max ' + fmt(p.heatPeak, 2) + ' mm';
        else if (p.key === state.heatRef) sub += ' \u00b7 heat reference';
      }
      lab.appendChild(el('span', 'sub', '(' + sub + ')'));
      box.appendChild(lab);
    });
  }

  function drawLegend() {
    var leg = $('legend'), labels = $('legend-labels');
    leg.textContent = '';
    labels.textContent = '';
    var n = heatColors.length;
    manifest.heatColors.forEach(function (hex, i) {
      var b = el('div', 'bin');
      b.style.background = hex;
      b.title = fmt(lastHeat.max * i / n, 3) + ' - ' + fmt(lastHeat.max * (i + 1) / n, 3) + ' mm';
      leg.appendChild(b);
    });
    [0, 0.5, 1].forEach(function (f) { labels.appendChild(el('span', '', fmt(lastHeat.max * f, 3) + (f === 1 ? ' mm' : ''))); });
    leg.style.opacity = labels.style.opacity = state.heat ? 1 : 0.45;
  }

  function buildPaneList() {
    var box = $('pane-list');
    box.textContent = '';
    panes.forEach(function (p, i) {
      var row = el('div', 'row'), lab = el('label');
      var cb = el('input');
      cb.type = 'checkbox';
      cb.checked = state.visible.indexOf(p.key) >= 0;
      cb.dataset.pane = p.key;
      cb.addEventListener('change', function () {
        var vis = panes.filter(function (q) {
          var c = box.querySelector('input[data-pane="' + q.key + '"]');
          return c && c.checked;
        }).map(function (q) { return q.key; });
        api.setPanes(vis);
      });
      lab.appendChild(cb);
      lab.appendChild(document.createTextNode(' ' + (i + 1) + ' ' + p.label + ' '));
      lab.appendChild(el('span', 'muted', '(' + p.kind + ')'));
      lab.addEventListener('click', function () { if (state.layout === 'toggle') api.setLayout('toggle', p.key); });
      row.appendChild(lab);
      box.appendChild(row);
    });
    var sel = $('heat-ref');
    sel.textContent = '';
    heatRefs().forEach(function (r) {
      var o = el('option', '', r.label);
      o.value = r.key;
      sel.appendChild(o);
    });
    sel.value = state.heatRef;
  }

  var rows = {};
  function buildShapeList() {
    var list = $('shape-list');
    list.textContent = '';
    manifest.groups.forEach(function (g) {
      var members = manifest.shapes.filter(function (s) { return s.group === g; });
      if (!members.length) return;
      var det = el('details');
      det.open = true;
      det.dataset.group = g;
      det.appendChild(el('summary', '', g + ' (' + members.length + ')'));
      members.forEach(function (s) {
        var row = el('div', 'shape'), name = el('span', 'name', s.name);
        var gen = Object.keys(s.facts).some(function (k) { return s.facts[k].kind === 'generated'; });
        if (gen) name.classList.add('gen');
        name.title = s.name;
        var range = el('input');
        range.type = 'range'; range.min = 0; range.max = 1; range.step = 0.01; range.value = 0;
        var val = el('span', 'val', '0');
        range.addEventListener('input', function () { api.setWeight(s.name, parseFloat(range.value)); api.select(s.name); });
        name.addEventListener('click', function () { api.select(s.name); });
        name.addEventListener('dblclick', function () { api.setWeight(s.name, (state.weights.get(s.name) || 0) > 0 ? 0 : 1); });
        row.appendChild(name); row.appendChild(range); row.appendChild(val);
        row.dataset.name = s.name;
        det.appendChild(row);
        rows[s.name] = { row: row, range: range, val: val };
      });
      list.appendChild(det);
    });
    $('search').addEventListener('input', filterShapes);
  }
  function filterShapes() {
    var q = $('search').value.trim().toLowerCase();
    Array.prototype.forEach.call(document.querySelectorAll('#shape-list details'), function (det) {
      var any = false;
      Array.prototype.forEach.call(det.querySelectorAll('.shape'), function (row) {
        var show = !q || row.dataset.name.toLowerCase().indexOf(q) >= 0;
        row.style.display = show ? '' : 'none';
        any = any || show;
      });
      det.style.display = any ? '' : 'none';
    });
  }
  function syncRows() {
    Object.keys(rows).forEach(function (n) {
      var w = state.weights.get(n) || 0, r = rows[n];
      if (parseFloat(r.range.value) !== w) r.range.value = w;
      r.val.textContent = fmt(w, 2);
      r.row.classList.toggle('sel', n === state.selected);
    });
    var active = [];
    state.weights.forEach(function (w, n) { if (w > 0) active.push(n); });
    $('active').textContent = active.length ? active.length + ' active' : '';
    $('heat').checked = state.heat;
    $('heat-ref').value = state.heatRef;
    Array.prototype.forEach.call(document.querySelectorAll('input[name=layout]'), function (r) { r.checked = r.value === state.layout; });
  }

  function factTable(obj) {
    var t = el('table');
    Object.keys(obj).forEach(function (k) {
      var v = obj[k], tr = el('tr');
      tr.appendChild(el('th', '', k));
      var td = el('td');
      if (v && typeof v === 'object' && !Array.isArray(v)) td.appendChild(factTable(v));
      else td.textContent = Array.isArray(v) ? v.join(', ') : String(v);
      tr.appendChild(td);
      t.appendChild(tr);
    });
    return t;
  }
  function weightsTable(weights) {
    // {region: {training: weight}}
    var regions = Object.keys(weights);
    if (!regions.length) return el('div', 'muted', 'none (plain transfer here)');
    var t = el('table');
    regions.forEach(function (r) {
      var tr = el('tr'), tw = weights[r];
      tr.appendChild(el('th', '', r));
      var parts = Object.keys(tw).filter(function (k) { return tw[k] !== 0; })
        .map(function (k) { return k + ' ' + fmt(tw[k], 3); });
      tr.appendChild(el('td', '', parts.length ? parts.join(', ') : '0'));
      t.appendChild(tr);
    });
    return t;
  }
  function drawFacts() {
    var box = $('facts');
    box.textContent = '';
    var name = state.selected;
    box.appendChild(el('h2', '', 'Selected shape'));
    if (!name || !shapeInfo[name]) {
      box.appendChild(el('div', 'muted', 'Click a shape name to see what is known about it.'));
    } else {
      var info = shapeInfo[name];
      box.appendChild(el('h1', '', name));
      box.appendChild(el('div', 'muted', 'group ' + info.group + ', weight ' + fmt(state.weights.get(name) || 0, 2)));
      var t = el('table');
      panes.forEach(function (p) {
        var tr = el('tr'), s = p.shapes[name];
        tr.appendChild(el('th', '', p.label));
        tr.appendChild(el('td', '', s ? 'peak ' + fmt(s.peak, 3) + ' mm, ' + s.count + ' points' +
          (s.subs.length > 1 ? ', inbetweens ' + s.subs.filter(function (x) { return x.name; })
            .map(function (x) { return x.name + '@' + x.w; }).join(' ') : '') : 'absent'));
        t.appendChild(tr);
      });
      box.appendChild(t);
      panes.forEach(function (p) {
        var f = info.facts[p.key];
        if (!f) return;
        box.appendChild(el('h2', '', p.label + ' (' + p.kind + ')'));
        var rest = {};
        Object.keys(f).forEach(function (k) { if (k !== 'regionWeights') rest[k] = f[k]; });
        box.appendChild(factTable(rest));
        if (f.regionWeights) {
          box.appendChild(el('div', 'muted', 'weights per region (training shape weight)'));
          box.appendChild(weightsTable(f.regionWeights));
        }
      });
    }
    box.appendChild(el('h2', '', 'Layer'));
    box.appendChild(factTable(manifest.facts));
    panes.forEach(function (p) {
      if (!p.info || !Object.keys(p.info).length) return;
      box.appendChild(el('h2', '', p.label + ' (' + p.kind + ')'));
      box.appendChild(factTable(p.info));
    });
  }

  // ---------------------------------------------------------------- API
  function changed() { syncRows(); drawFacts(); requestRender(); }
  var api = {
    setWeight: function (name, w) {
      if (!(name in shapeInfo)) throw new Error('no shape ' + name);
      w = Math.max(0, Math.min(1, Number(w) || 0));
      if (w > 0) state.weights.set(name, w); else state.weights.delete(name);
      changed();
    },
    setWeights: function (obj) {
      state.weights.clear();
      Object.keys(obj || {}).forEach(function (n) { api.setWeight(n, obj[n]); });
      changed();
    },
    clear: function () { state.weights.clear(); changed(); },
    select: function (name) { state.selected = name in shapeInfo ? name : null; syncRows(); drawFacts(); },
    setView: function (name) {
      var v = VIEWS[name === 'three-quarter' ? 'threequarter' : name];
      if (name === 'reset') v = VIEWS.front;
      if (!v) throw new Error('no view ' + name);
      state.yaw = v.yaw; state.pitch = v.pitch;
      if (name === 'reset') { state.zoom = 1; state.panX = state.panY = 0; }
      requestRender();
    },
    showHeatmap: function (on, ref) {
      state.heat = on === undefined ? true : !!on;
      if (ref !== undefined) {
        if (ref !== 'neutral' && !paneByKey[ref]) throw new Error('no pane ' + ref);
        state.heatRef = ref;
      }
      changed();
    },
    setHeatMax: function (mm) { state.heatMax = mm > 0 ? Number(mm) : null; requestRender(); },
    setPanes: function (keys) {
      keys.forEach(function (k) { if (!paneByKey[k]) throw new Error('no pane ' + k); });
      state.visible = panes.map(function (p) { return p.key; }).filter(function (k) { return keys.indexOf(k) >= 0; });
      Array.prototype.forEach.call(document.querySelectorAll('#pane-list input'), function (c) {
        c.checked = state.visible.indexOf(c.dataset.pane) >= 0;
      });
      requestRender();
    },
    setLayout: function (layout, current) {
      if (layout !== 'side' && layout !== 'toggle') throw new Error('layout is side or toggle');
      state.layout = layout;
      if (current !== undefined) {
        if (!paneByKey[current]) throw new Error('no pane ' + current);
        state.current = current;
      }
      changed();
    },
    project: project,
    // deformed points of a pane (mm, the page's frame) at the current weights
    points: function (paneKey) {
      if (!paneByKey[paneKey]) throw new Error('no pane ' + paneKey);
      return Array.from(deformed(paneByKey[paneKey]));
    },
    render: function () { render(); },
    panes: function () { return panes.map(function (p) { return { key: p.key, label: p.label, kind: p.kind }; }); },
    shapes: function () { return manifest.shapes.map(function (s) { return s.name; }); },
    state: function () {
      var w = {};
      state.weights.forEach(function (v, k) { w[k] = v; });
      return { weights: w, selected: state.selected, yaw: state.yaw, pitch: state.pitch, zoom: state.zoom,
               heat: state.heat, heatRef: state.heatRef, heatMax: lastHeat.max, layout: state.layout,
               visible: state.visible.slice(), current: state.current, errors: errors.slice() };
    }
  };
  window.review = api;

  // #shape=jawOpen&w=1 | #weights=jawOpen:1,eyeBlinkLeft:0.5 & view= & heat=1 & ref= & max= &
  // panes=a,b & layout=toggle & pane=k & select= & yaw= & pitch= & zoom= & panx= & pany= (radii) & canvas=WxH &
  // probe=i,j,... (screen positions of these points in data-review-layout)
  function applyHash() {
    var h = location.hash.replace(/^#/, '');
    if (!h) return;
    var q = {};
    h.split('&').forEach(function (kv) {
      if (!kv) return;
      var i = kv.indexOf('=');
      q[decodeURIComponent(i < 0 ? kv : kv.slice(0, i))] = i < 0 ? '1' : decodeURIComponent(kv.slice(i + 1));
    });
    var weights = null;
    if (q.shape) { weights = {}; weights[q.shape] = q.w === undefined ? 1 : parseFloat(q.w); }
    if (q.weights) {
      weights = weights || {};
      q.weights.split(',').forEach(function (p) {
        var i = p.lastIndexOf(':');
        if (p) weights[i < 0 ? p : p.slice(0, i)] = i < 0 ? 1 : parseFloat(p.slice(i + 1));
      });
    }
    if (weights) api.setWeights(weights);
    if (q.select || q.shape || weights) api.select(q.select || q.shape || Object.keys(weights)[0]);
    if (q.view) api.setView(q.view);
    if (q.yaw !== undefined) state.yaw = parseFloat(q.yaw) * Math.PI / 180;
    if (q.pitch !== undefined) state.pitch = parseFloat(q.pitch) * Math.PI / 180;
    if (q.zoom !== undefined) state.zoom = parseFloat(q.zoom) || 1;
    if (q.panx !== undefined) state.panX = parseFloat(q.panx) || 0;
    if (q.pany !== undefined) state.panY = parseFloat(q.pany) || 0;
    if (q.panes) api.setPanes(q.panes.split(','));
    if (q.layout || q.pane) api.setLayout(q.layout || 'toggle', q.pane);
    if (q.max !== undefined) api.setHeatMax(parseFloat(q.max));
    if (q.heat !== undefined || q.ref !== undefined) api.showHeatmap(q.heat === undefined ? state.heat : q.heat !== '0', q.ref);
    if (q.canvas) {
      // a fixed canvas size in CSS px (e.g. 640x540): the same layout whatever the window
      var m = /^(\d+)x(\d+)$/.exec(q.canvas);
      if (!m) throw new Error('canvas must be WIDTHxHEIGHT');
      canvas.style.right = canvas.style.bottom = 'auto';
      canvas.style.width = m[1] + 'px';
      canvas.style.height = m[2] + 'px';
    }
    if (q.probe) state.probe = q.probe.split(',').map(function (s) { return parseInt(s, 10); });
  }

  function bindEvents() {
    Array.prototype.forEach.call(document.querySelectorAll('button[data-view]'), function (b) {
      b.addEventListener('click', function () { api.setView(b.dataset.view); });
    });
    $('zero').addEventListener('click', function () { api.clear(); });
    $('heat').addEventListener('change', function () { api.showHeatmap($('heat').checked); });
    $('heat-ref').addEventListener('change', function () { api.showHeatmap(state.heat, $('heat-ref').value); });
    $('heat-max').addEventListener('input', function () { api.setHeatMax(parseFloat($('heat-max').value)); });
    Array.prototype.forEach.call(document.querySelectorAll('input[name=layout]'), function (r) {
      r.addEventListener('change', function () { if (r.checked) api.setLayout(r.value); });
    });
    var drag = null;
    canvas.addEventListener('contextmenu', function (e) { e.preventDefault(); });
    canvas.addEventListener('pointerdown', function (e) {
      drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey };
      canvas.setPointerCapture(e.pointerId);
    });
    canvas.addEventListener('pointermove', function (e) {
      if (!drag) return;
      var dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag.x = e.clientX; drag.y = e.clientY;
      if (drag.pan) {
        var s = 2.2 / (canvas.clientHeight * state.zoom);
        state.panX += dx * s; state.panY -= dy * s;
      } else {
        state.yaw += dx * 0.01;
        state.pitch = Math.max(-1.5, Math.min(1.5, state.pitch + dy * 0.01));
      }
      requestRender();
    });
    canvas.addEventListener('pointerup', function () { drag = null; });
    canvas.addEventListener('wheel', function (e) {
      e.preventDefault();
      state.zoom = Math.max(0.2, Math.min(20, state.zoom * Math.exp(-e.deltaY * 0.0015)));
      requestRender();
    }, { passive: false });
    canvas.addEventListener('dblclick', function () { api.setView('reset'); });
    window.addEventListener('keydown', function (e) {
      if (e.target && (e.target.tagName === 'INPUT' || e.target.tagName === 'SELECT')) return;
      var k = e.key;
      if (k === 'f') api.setView('front');
      else if (k === 's') api.setView('side');
      else if (k === 't') api.setView('threequarter');
      else if (k === 'h') api.showHeatmap(!state.heat);
      else if (k >= '1' && k <= '9' && panes[+k - 1]) api.setLayout('toggle', panes[+k - 1].key);
    });
    window.addEventListener('resize', requestRender);
    window.addEventListener('hashchange', function () { safe(applyHash); requestRender(); });
  }

  // ---------------------------------------------------------------- start
  function start() {
    $('title').textContent = manifest.title;
    buildPaneList();
    buildShapeList();
    if (!gl) {
      $('nogl').hidden = false;
      root.setAttribute('data-review-ready', 'no-webgl2');
      window.__reviewReady = false;
      drawFacts();
      return;
    }
    setupGL();
    bindEvents();
    safe(applyHash);         // a bad URL hash (e.g. an unknown shape) is reported; the page still works
    syncRows();
    drawFacts();
    render();
    window.__reviewReady = true;
    root.setAttribute('data-review-ready', '1');
    root.setAttribute('data-review-ready-ms', String(Math.round(performance.now())));
  }
  safe(start);
}());
