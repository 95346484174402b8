/* The demo page's interactive parts, on top of shade.js and the data in assets/data.js
 * (window.PHONGFIT_DATA, written by phongfit/demo/live.py):
 *   - the live view <canvas id="live">: sliders for ka, kd, ks, log shininess, model and
 *     light direction; loss and relative errors against the target ("be the optimiser");
 *     "watch phongfit fit it" plays the fit's recorded iterations (fit(..., history=True));
 *   - identifiability: moving the spotlight off the highlight, the Gauss-Newton standard
 *     error of n from the information matrix of the visible samples;
 *   - Phong against Blinn-Phong at the converted exponent and at 4α.
 * URL fragment: #ka=r,g,b&kd=r,g,b&ks=r,g,b&n=x&model=blinn-phong|phong sets the live
 * material; window.phongfit.applied is the fragment last drawn (for tests).
 */
(function () {
  'use strict';
  var D = window.PHONGFIT_DATA, S = window.PhongfitShade;
  if (!D || !S) return;
  var api = window.phongfit = { frames: 0, applied: null, playback: 'idle' };
  var gb = new S.GBuffer(D.gbuffer);
  var scene = D.scene, names = D.names;
  var BG = D.display_background;  // sRGB 0..255 of uncovered pixels on the page
  var $ = function (id) { return document.getElementById(id); };

  function toMaterial(x) {
    var v = function (n) { return x[names.indexOf(n)]; };
    return {
      ambient: [v('ka.r'), v('ka.g'), v('ka.b'), v('ka.a')],
      diffuse: [v('kd.r'), v('kd.g'), v('kd.b'), v('kd.a')],
      specular: [v('ks.r'), v('ks.g'), v('ks.b'), v('ks.a')],
      shininess: v('shininess'), emission: [v('ke.r'), v('ke.g'), v('ke.b')]
    };
  }
  var GROUP = { ka: 'ambient', kd: 'diffuse', ks: 'specular', ke: 'emission' };
  function param(m, name) {
    if (name === 'shininess') return m.shininess;
    var p = name.split('.');
    return m[GROUP[p[0]]]['rgba'.indexOf(p[1])];
  }
  function copy(m) { return JSON.parse(JSON.stringify(m)); }

  function draw(canvas, values, display) {
    var ctx = canvas.getContext('2d');
    var img = ctx.createImageData(gb.width, gb.height);
    S.toImageData(gb, values, img, scene.image.background, display === false ? null : BG);
    ctx.putImageData(img, 0, 0);
  }

  // target RGB at the samples (uint16 over [lo, hi])
  var tq = S.decode(D.target.rgb, Uint16Array), target = new Float64Array(tq.length);
  for (var i = 0; i < tq.length; i++) target[i] = D.target.lo + tq[i] * (D.target.hi - D.target.lo) / 65535;
  function pageLoss(values) {  // demo/compute.py's page_loss: mean squared RGB difference
    var s = 0;
    for (var i = 0; i < gb.n; i++) for (var c = 0; c < 3; c++) {
      var d = values[4 * i + c] - target[3 * i + c]; s += d * d;
    }
    return s / (3 * gb.n);
  }

  // ------------------------------------------------------------------ live view
  var live = new S.Renderer(gb, scene);
  var truth = toMaterial(D.truth);
  var state = { m: toMaterial(D.start), model: scene.model };
  var canvas = $('live');
  var sliders = document.querySelectorAll('input[data-param]');
  var nSlider = $('n-slider'), N_LO = D.shininess_range[0], N_HI = D.shininess_range[1];
  function nToSlider(n) {
    var t = (Math.log10(Math.max(n, N_LO)) - Math.log10(N_LO)) / (Math.log10(N_HI) - Math.log10(N_LO));
    return Math.round(1000 * Math.min(Math.max(t, 0), 1));
  }
  function sliderToN(v) { return Math.pow(10, Math.log10(N_LO) + (Math.log10(N_HI) - Math.log10(N_LO)) * v / 1000); }
  function fmt(v, d) { return Number(v).toPrecision(d || 4); }

  function syncControls() {
    sliders.forEach(function (s) {
      var v = param(state.m, s.dataset.param);
      s.value = v;
      var out = $('v-' + s.dataset.param.replace('.', '-'));
      if (out) out.textContent = fmt(v, 3);
    });
    ['ka', 'kd', 'ks'].forEach(function (g) {
      var c = state.m[GROUP[g]];
      $('pick-' + g).value = '#' + [0, 1, 2].map(function (k) {
        return ('0' + S.srgb8(c[k]).toString(16)).slice(-2); }).join('');
    });
    nSlider.value = nToSlider(state.m.shininess);
    $('n-value').textContent = fmt(state.m.shininess, 4);
    $('model').value = state.model;
  }

  function render() {
    var values = live.shade(state.m, state.model);
    draw(canvas, values);
    var loss = pageLoss(values);
    $('loss').textContent = loss.toExponential(2);
    D.free.forEach(function (name) {
      var t = param(truth, name), v = param(state.m, name);
      var el = $('rel-' + name.replace('.', '-'));
      if (el) el.textContent = (100 * Math.abs(v - t) / Math.max(Math.abs(t), D.rel_floor)).toFixed(1) + ' %';
    });
    api.frames++;
    return loss;
  }
  api.render = render;
  api.state = state;

  sliders.forEach(function (s) {
    s.addEventListener('input', function () {
      var p = s.dataset.param.split('.');
      state.m[GROUP[p[0]]]['rgba'.indexOf(p[1])] = parseFloat(s.value);
      syncControls(); render();
    });
  });
  // a colour picked for a coefficient: its sRGB code decoded to linear, per channel
  function srgbDecode(v) { return v <= 0.04045 ? v / 12.92 : Math.pow((v + 0.055) / 1.055, 2.4); }
  ['ka', 'kd', 'ks'].forEach(function (g) {
    $('pick-' + g).addEventListener('input', function (ev) {
      var hex = ev.target.value, c = state.m[GROUP[g]];
      for (var k = 0; k < 3; k++) c[k] = srgbDecode(parseInt(hex.substr(1 + 2 * k, 2), 16) / 255);
      syncControls(); render();
    });
  });
  nSlider.addEventListener('input', function () {
    state.m.shininess = sliderToN(parseFloat(nSlider.value)); syncControls(); render();
  });
  $('model').addEventListener('change', function () { state.model = $('model').value; render(); });

  // light direction: azimuth/elevation of the first directional light
  var keyIndex = scene.lights.findIndex(function (l) { return l.type === 'directional'; });
  var az = $('light-az'), el = $('light-el'), key0 = keyIndex >= 0 ? scene.lights[keyIndex] : null;
  if (key0) {
    var d0 = key0.direction, r0 = Math.hypot(d0[0], d0[1], d0[2]);
    // direction the light travels: (sin az cos el, −sin el, −cos az cos el) · r
    az.value = Math.round(Math.atan2(d0[0], -d0[2]) * 180 / Math.PI);
    el.value = Math.round(Math.asin(-d0[1] / r0) * 180 / Math.PI);
    var moveKey = function () {
      var a = az.value * Math.PI / 180, e = el.value * Math.PI / 180, l = copy(key0);
      l.direction = [Math.sin(a) * Math.cos(e), -Math.sin(e), -Math.cos(a) * Math.cos(e)];
      live.setLight(keyIndex, l);
      $('light-value').textContent = az.value + '°, ' + el.value + '°';
      render();
    };
    az.addEventListener('input', moveKey); el.addEventListener('input', moveKey);
    api.resetLight = function () { live.setLight(keyIndex, copy(key0)); };
  } else {
    $('light-controls').hidden = true;
    api.resetLight = function () {};
  }
  $('reset').addEventListener('click', function () {
    state.m = toMaterial(D.start); state.model = scene.model; api.resetLight();
    syncControls(); render();
  });

  // ------------------------------------------------------------------ fragment contract
  function applyFragment() {
    var h = location.hash.replace(/^#/, '');
    if (!h) return false;
    var kv = {};
    h.split('&').forEach(function (p) { var a = p.split('='); if (a.length === 2) kv[a[0]] = decodeURIComponent(a[1]); });
    var m = copy(state.m);
    var colours = function (s) { return s.split(',').map(Number); };
    ['ka', 'kd', 'ks'].forEach(function (g) {
      if (kv[g] !== undefined) {
        var c = colours(kv[g]);
        if (c.length === 3 && c.every(isFinite)) for (var k = 0; k < 3; k++) m[GROUP[g]][k] = c[k];
      }
    });
    if (kv.n !== undefined && isFinite(Number(kv.n))) m.shininess = Number(kv.n);
    state.m = m;
    if (kv.model === 'phong' || kv.model === 'blinn-phong') state.model = kv.model;
    api.resetLight();
    syncControls(); render();
    api.applied = location.hash;
    return true;
  }
  window.addEventListener('hashchange', applyFragment);

  // ------------------------------------------------------------------ playback of the fit
  var curve = $('losscurve');
  function drawCurve(losses, upto) {
    var ctx = curve.getContext('2d'), w = curve.width, h = curve.height;
    ctx.fillStyle = '#fff'; ctx.fillRect(0, 0, w, h);
    var logs = losses.map(function (v) { return Math.log10(Math.max(v, 1e-12)); });
    var lo = Math.min.apply(null, logs), hi = Math.max.apply(null, logs);
    if (hi - lo < 1e-9) hi = lo + 1;
    var X = function (k) { return 62 + (w - 72) * k / Math.max(losses.length - 1, 1); };
    var Y = function (v) { return 12 + (h - 34) * (hi - v) / (hi - lo); };
    ctx.strokeStyle = '#999'; ctx.beginPath(); ctx.moveTo(58, 8); ctx.lineTo(58, h - 20); ctx.lineTo(w - 6, h - 20); ctx.stroke();
    ctx.fillStyle = '#333'; ctx.font = '12px sans-serif';
    ctx.fillText('loss (MSE, log scale) against iteration', 70, h - 5);
    if (upto < 0) { ctx.fillText('press “watch phongfit fit it”', 80, h / 2); return; }
    ctx.fillText(Math.pow(10, hi).toExponential(1), 2, 16); ctx.fillText(Math.pow(10, lo).toExponential(1), 2, h - 22);
    ctx.strokeStyle = '#000'; ctx.beginPath();
    for (var k = 0; k <= upto; k++) { if (k === 0) ctx.moveTo(X(k), Y(logs[k])); else ctx.lineTo(X(k), Y(logs[k])); }
    ctx.stroke();
    ctx.fillStyle = '#c00';
    for (k = 0; k <= upto; k++) { ctx.beginPath(); ctx.arc(X(k), Y(logs[k]), 3, 0, 2 * Math.PI); ctx.fill(); }
  }
  drawCurve([1, 1], -1);
  var timer = null;
  $('watch').addEventListener('click', function () {
    if (timer) clearTimeout(timer);
    var rows = D.history.x, kinds = D.history.kind, losses = [];
    state.model = scene.model; api.resetLight(); api.playback = 'playing';
    var k = 0;
    (function step() {
      state.m = toMaterial(rows[k]);
      syncControls();
      losses.push(render());
      drawCurve(losses.concat(new Array(rows.length - losses.length).fill(losses[losses.length - 1])), k);
      $('playback-status').textContent = 'iteration ' + k + ' of ' + (rows.length - 1) + ' (' + kinds[k] + '), loss ' + losses[k].toExponential(2);
      k++;
      if (k < rows.length) timer = setTimeout(step, D.playback_ms);
      else { timer = null; api.playback = 'done'; }
    })();
  });

  // ------------------------------------------------------------------ identifiability
  var L = D.lesson, lessonScene = JSON.parse(JSON.stringify(scene));
  lessonScene.lights = [L.spot];
  var lesson = new S.Renderer(gb, lessonScene);
  function spotAt(t) {
    var s = copy(L.spot), a = L.aim_highlight, b = L.aim_hidden;
    var aim = [0, 1, 2].map(function (k) { return a[k] + (b[k] - a[k]) * t; });
    s.direction = [0, 1, 2].map(function (k) { return aim[k] - s.position[k]; });
    return s;
  }
  /* Gauss-Newton standard errors of the free parameters (ka, kd, ks per channel and n)
   * at the true material: F = JᵀJ/σ² over the RGB of every visible sample, inverted. */
  function stderrN(renderer) {
    var lin = renderer.linear(), sp = renderer.specular(truth.shininess, renderer.model, true);
    var n = gb.n, p = 10, F = [], a, b, i, c;
    for (a = 0; a < p; a++) { F.push(new Float64Array(p)); }
    var col = new Float64Array(p);
    for (i = 0; i < n; i++) for (c = 0; c < 3; c++) {
      col.fill(0);
      col[c] = lin.A[3 * i + c]; col[3 + c] = lin.D[3 * i + c]; col[6 + c] = sp.S[3 * i + c];
      col[9] = truth.specular[c] * sp.dS[3 * i + c] / truth.shininess;  // ∂/∂n = ∂/∂log n / n
      for (a = 0; a < p; a++) if (col[a] !== 0) for (b = a; b < p; b++) F[a][b] += col[a] * col[b];
    }
    var s2 = L.sigma * L.sigma;
    for (a = 0; a < p; a++) for (b = 0; b < a; b++) F[a][b] = F[b][a];
    // Cholesky of the Jacobi-scaled F; a vanishing pivot means n is not identifiable
    var d = [];
    for (a = 0; a < p; a++) d.push(F[a][a] > 0 ? 1 / Math.sqrt(F[a][a]) : 0);
    if (d[9] === 0) return Infinity;
    var M = F.map(function (row, r) { return Array.from(row, function (v, k) { return v * d[r] * d[k]; }); });
    var Lc = M.map(function () { return new Float64Array(p); });
    for (a = 0; a < p; a++) {
      for (b = 0; b <= a; b++) {
        var sum = M[a][b];
        for (var k = 0; k < b; k++) sum -= Lc[a][k] * Lc[b][k];
        if (a === b) { if (!(sum > 1e-13)) return Infinity; Lc[a][a] = Math.sqrt(sum); }
        else Lc[a][b] = sum / Lc[b][b];
      }
    }
    // (M⁻¹)_99 = ‖L⁻¹ e_9‖²: forward substitution
    var y = new Float64Array(p);
    for (a = 0; a < p; a++) {
      var s = a === 9 ? 1 : 0;
      for (k = 0; k < a; k++) s -= Lc[a][k] * y[k];
      y[a] = s / Lc[a][a];
    }
    var v = 0;
    for (a = 0; a < p; a++) v += y[a] * y[a];
    return Math.sqrt(v * s2) * d[9];
  }
  api.stderrN = function (t) { lesson.setLight(0, spotAt(t)); lesson._lin = null; return stderrN(lesson); };
  var seHighlight = api.stderrN(0);
  $('se-highlight').textContent = '±' + fmt(seHighlight, 3);
  var spotSlider = $('spot-move');
  function lessonUpdate() {
    var t = spotSlider.value / 100;
    lesson.setLight(0, spotAt(t)); lesson._lin = null;
    var se = stderrN(lesson);
    draw($('lesson-live'), lesson.shade(truth, scene.model));
    $('se-now').textContent = isFinite(se) ? '±' + fmt(se, 3) : '∞ (not identifiable)';
    $('se-ratio').textContent = isFinite(se) ? (se / seHighlight).toPrecision(3) + '×' : '∞';
  }
  spotSlider.addEventListener('input', lessonUpdate);

  // ------------------------------------------------------------------ Phong vs Blinn-Phong
  var ph = D.phong, cmp = new S.Renderer(gb, scene);
  var alphaSlider = $('alpha');
  function heat(values, other, scale) {  // signed mean RGB difference, red > 0, blue < 0
    var out = new Float64Array(4 * gb.n), rms = 0;
    for (var i = 0; i < gb.n; i++) {
      var d = 0;
      for (var c = 0; c < 3; c++) { var e = values[4 * i + c] - other[4 * i + c]; d += e / 3; rms += e * e; }
      var t = Math.max(-1, Math.min(1, d / scale));
      // linear values whose sRGB codes form a white-centred red/blue ramp
      var r = t < 0 ? 1 + t : 1, g = 1 - Math.abs(t), b = t > 0 ? 1 - t : 1;
      out[4 * i] = Math.pow(r, 2.2); out[4 * i + 1] = Math.pow(g, 2.2); out[4 * i + 2] = Math.pow(b, 2.2);
      out[4 * i + 3] = 1;
    }
    return { img: out, rms: Math.sqrt(rms / (3 * gb.n)) };
  }
  function phongUpdate() {
    var k = parseInt(alphaSlider.value, 10), alpha = ph.alpha[k], beta = ph.beta[k];
    var m = copy(truth);
    m.shininess = alpha; var P = cmp.shade(m, 'phong');
    m.shininess = beta; var B1 = cmp.shade(m, 'blinn-phong');
    m.shininess = 4 * alpha; var B4 = cmp.shade(m, 'blinn-phong');
    var scale = 1e-6;
    for (var i = 0; i < gb.n; i++) for (var c = 0; c < 3; c++) {
      scale = Math.max(scale, Math.abs(P[4 * i + c] - B1[4 * i + c]), Math.abs(P[4 * i + c] - B4[4 * i + c]));
    }
    var h1 = heat(P, B1, scale), h4 = heat(P, B4, scale);
    draw($('phong-a'), P); draw($('blinn-conv'), B1); draw($('blinn-4a'), B4);
    draw($('diff-conv'), h1.img); draw($('diff-4a'), h4.img);
    $('alpha-value').textContent = fmt(alpha, 4);
    $('beta-conv').textContent = fmt(beta, 4);
    $('beta-4a').textContent = fmt(4 * alpha, 4);
    $('rms-conv').textContent = h1.rms.toExponential(2);
    $('rms-4a').textContent = h4.rms.toExponential(2);
    $('diff-scale').textContent = '±' + scale.toPrecision(2);
  }
  alphaSlider.addEventListener('input', phongUpdate);

  // ------------------------------------------------------------------ frame rate
  /* Median time of `frames` full slider updates (shininess and colours change every
   * frame: specular sums, combine, sRGB, putImageData); frames/s = 1000 / median ms. */
  api.benchmark = function (frames) {
    var times = [], m0 = copy(state.m);
    for (var f = 0; f < frames; f++) {
      state.m.shininess = 2 + 200 * (f % 10) / 10;
      state.m.diffuse[0] = 0.2 + 0.05 * (f % 7);
      var t0 = performance.now();
      render();
      times.push(performance.now() - t0);
    }
    state.m = m0; syncControls(); render();
    times.sort(function (a, b) { return a - b; });
    var med = times[Math.floor(times.length / 2)];
    return { median_ms: med, fps: 1000 / med, frames: frames };
  };

  // ------------------------------------------------------------------ start
  document.querySelectorAll('.interactive').forEach(function (e) { e.hidden = false; });
  document.querySelectorAll('.static-only').forEach(function (e) { e.classList.add('has-live'); });
  if (!applyFragment()) { syncControls(); render(); }
  lessonUpdate();
  phongUpdate();
  api.ready = true;
})();
