/* phongfit's lighting equation in JavaScript: the live renderer of the demo page.
 *
 * A port of phongfit/shading.py (OpenGL's fixed-function lighting: global ambient,
 * directional, point, spot and tube lights; Phong and Blinn-Phong) and of the 8-bit sRGB
 * encoding of phongfit/io.py (clip to [0, 1], IEC 61966-2-1, round to the nearest code),
 * so that the canvas shows what `phongfit render -o x.png` writes (checked in
 * tests/test_demo.py).  As in shading.py the work is split in two:
 * terms(light) — everything independent of the material, recomputed only when a light
 * or the model changes — and combine(material) — ke + ka A + kd D + ks S(n) per sample.
 */
(function (root) {
  'use strict';

  var MIN_DISTANCE = 1e-6;   // shading.py: d is clamped below for the attenuation
  var POW_FLOOR = 1e-20;     // shading.py: safe_pow's floor (0**0 = 1)

  function decode(b64, Type) {
    var bin = atob(b64), bytes = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Type(bytes.buffer);
  }

  function safePow(b, e) {
    b = b < 0 ? 0 : (b > 1 ? 1 : b);
    if (b > 0) return Math.exp(e * Math.log(b > POW_FLOOR ? b : POW_FLOOR));
    return e === 0 ? 1 : 0;
  }

  function norm3(v) {
    var s = Math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    return [v[0] / s, v[1] / s, v[2] / s];
  }

  /* The G-buffer: samples with pixel index, position P, normal N and view vector V. */
  function GBuffer(g) {
    this.width = g.width; this.height = g.height; this.spp = g.samples_per_pixel;
    this.pixel = decode(g.pixel_index, Uint32Array);
    this.P = decode(g.position, Float32Array);
    this.N = decode(g.normal, Float32Array);
    this.V = decode(g.view, Float32Array);
    this.n = this.pixel.length;
    var cov = new Float64Array(this.width * this.height);
    for (var i = 0; i < this.n; i++) cov[this.pixel[i]] += 1 / this.spp;
    this.coverage = cov;
  }

  /* Material-independent terms of one light for every sample (shading.py's
   * shading_terms, one light): ambient weight aw = Σ w, diffuse weight dw = Σ max(N·L,0) w,
   * and per node the specular weight [N·L > 0] w and base (N·H or R·V in [0, 1]). */
  function lightTerms(gb, light, model) {
    var n = gb.n, P = gb.P, N = gb.N, V = gb.V;
    var nodes = [], scale = 1, k, i;
    if (light.type === 'directional') {
      var d = norm3(light.direction);
      nodes.push({ L: [-d[0], -d[1], -d[2]], w: null });
    } else {
      var positions = [];
      if (light.type === 'tube') {
        var ks = light.samples;
        scale = 1 / ks;
        for (k = 0; k < ks; k++) {
          var t = (k + 0.5) / ks;
          positions.push([light.start[0] + (light.end[0] - light.start[0]) * t,
                          light.start[1] + (light.end[1] - light.start[1]) * t,
                          light.start[2] + (light.end[2] - light.start[2]) * t]);
        }
      } else {
        positions.push(light.position);
      }
      var att = light.attenuation || [1, 0, 0];
      var axis = light.type === 'spot' ? norm3(light.direction) : null;
      var cut = light.type === 'spot' ? light.cutoff_deg : 180;
      var cosCut = cut === 90 ? 0 : Math.cos(cut * Math.PI / 180);
      for (k = 0; k < positions.length; k++) {
        var q = positions[k], L = new Float64Array(3 * n), w = new Float64Array(n);
        for (i = 0; i < n; i++) {
          var dx = q[0] - P[3 * i], dy = q[1] - P[3 * i + 1], dz = q[2] - P[3 * i + 2];
          var sq = dx * dx + dy * dy + dz * dz, ok = sq > 1e-24;
          var inv = ok ? 1 / Math.sqrt(sq) : 0;
          var dist = Math.max(sq * inv, MIN_DISTANCE);
          L[3 * i] = dx * inv; L[3 * i + 1] = dy * inv; L[3 * i + 2] = dz * inv;
          var a = 1 / (att[0] + att[1] * dist + att[2] * dist * dist);
          if (axis !== null && cut !== 180) {
            var c = -(L[3 * i] * axis[0] + L[3 * i + 1] * axis[1] + L[3 * i + 2] * axis[2]);
            c = c > 0 ? c : 0;
            a *= c >= cosCut ? safePow(c, light.exponent) : 0;
          }
          w[i] = a;
        }
        nodes.push({ L: L, w: w });
      }
    }
    var aw = new Float64Array(n), dw = new Float64Array(n), spec = [];
    for (k = 0; k < nodes.length; k++) {
      var nd = nodes[k], Lk = nd.L, wk = nd.w, constL = !(Lk instanceof Float64Array);
      var sw = new Float64Array(n), sb = new Float64Array(n);
      for (i = 0; i < n; i++) {
        var lx, ly, lz;
        if (constL) { lx = Lk[0]; ly = Lk[1]; lz = Lk[2]; }
        else { lx = Lk[3 * i]; ly = Lk[3 * i + 1]; lz = Lk[3 * i + 2]; }
        var nx = N[3 * i], ny = N[3 * i + 1], nz = N[3 * i + 2];
        var vx = V[3 * i], vy = V[3 * i + 1], vz = V[3 * i + 2];
        var wi = wk === null ? 1 : wk[i];
        var ndl = nx * lx + ny * ly + nz * lz;
        aw[i] += wi;
        dw[i] += (ndl > 0 ? ndl : 0) * wi;
        sw[i] = ndl > 0 ? wi : 0;
        var b;
        if (model === 'phong') {
          var rx = 2 * ndl * nx - lx, ry = 2 * ndl * ny - ly, rz = 2 * ndl * nz - lz;
          b = rx * vx + ry * vy + rz * vz;
        } else {
          var hx = lx + vx, hy = ly + vy, hz = lz + vz, hs = hx * hx + hy * hy + hz * hz;
          if (hs > 1e-24) { var hi = 1 / Math.sqrt(hs); b = (nx * hx + ny * hy + nz * hz) * hi; }
          else b = nx * nx + ny * ny + nz * nz;  // H falls back to N
        }
        sb[i] = b < 0 ? 0 : (b > 1 ? 1 : b);
      }
      // log b once (safe_pow's exp(n log max(b, 1e-20)) for b > 0; b = 0 kept apart), and
      // the samples the node lights at all
      var idx = [], lb = [];
      for (i = 0; i < n; i++) if (sw[i] !== 0) {
        idx.push(i); lb.push(sb[i] > 0 ? Math.log(sb[i] > POW_FLOOR ? sb[i] : POW_FLOOR) : -Infinity);
      }
      spec.push({ w: sw, b: sb, idx: Int32Array.from(idx), logb: Float64Array.from(lb) });
    }
    return { scale: scale, aw: aw, dw: dw, spec: spec };
  }

  function nonzero(c) { return c[0] !== 0 || c[1] !== 0 || c[2] !== 0; }

  /* A renderer of one scene (lights, global ambient, model) on one G-buffer. */
  function Renderer(gb, scene) {
    this.gb = gb;
    this.scene = scene;
    this.lights = scene.lights.map(function (l) { return JSON.parse(JSON.stringify(l)); });
    this.model = scene.model;
    this._cache = {};   // light index + model -> terms
    this._version = 0;
  }

  Renderer.prototype.setLight = function (i, light) {
    this.lights[i] = light;
    for (var key in this._cache) if (key.split('|')[0] === String(i)) delete this._cache[key];
    this._S = null;
  };

  Renderer.prototype.terms = function (i, model) {
    var key = i + '|' + model;
    if (!this._cache[key]) this._cache[key] = lightTerms(this.gb, this.lights[i], model);
    return this._cache[key];
  };

  /* A (3n) and D (3n): ambient and diffuse sums, independent of the model. */
  Renderer.prototype.linear = function () {
    var n = this.gb.n, A = new Float64Array(3 * n), D = new Float64Array(3 * n), i, c, l;
    var ga = this.scene.global_ambient;
    for (i = 0; i < n; i++) for (c = 0; c < 3; c++) A[3 * i + c] = ga[c];
    for (l = 0; l < this.lights.length; l++) {
      var light = this.lights[l];
      if (!nonzero(light.ambient) && !nonzero(light.diffuse) && !nonzero(light.specular)) continue;
      var t = this.terms(l, this.model), s = t.scale;
      for (i = 0; i < n; i++) for (c = 0; c < 3; c++) {
        A[3 * i + c] += s * light.ambient[c] * t.aw[i];
        D[3 * i + c] += s * light.diffuse[c] * t.dw[i];
      }
    }
    return { A: A, D: D };
  };

  /* S(n) (3n) = Σ_j w_j [N·L_j > 0] b_j^n Ls_j for the model, and with dlog its
   * derivative in log n (for the information matrix of the identifiability section). */
  Renderer.prototype.specular = function (shininess, model, dlog) {
    var key = shininess + '|' + model + '|' + this._lightsKey();
    if (!dlog && this._S && this._SKey === key) return this._S;
    var n = this.gb.n, S = new Float64Array(3 * n), dS = dlog ? new Float64Array(3 * n) : null;
    for (var l = 0; l < this.lights.length; l++) {
      var light = this.lights[l];
      if (!nonzero(light.specular)) continue;
      var t = this.terms(l, model), s = t.scale;
      var cr = s * light.specular[0], cg = s * light.specular[1], cb = s * light.specular[2];
      for (var k = 0; k < t.spec.length; k++) {
        var w = t.spec[k].w, b = t.spec[k].b, idx = t.spec[k].idx, logb = t.spec[k].logb;
        var zeroPow = shininess === 0 ? 1 : 0;
        for (var j = 0; j < idx.length; j++) {
          var i = idx[j];
          var p = w[i] * (logb[j] === -Infinity ? zeroPow : Math.exp(shininess * logb[j]));
          S[3 * i] += p * cr; S[3 * i + 1] += p * cg; S[3 * i + 2] += p * cb;
          if (dlog) {
            var q = p * shininess * Math.log(Math.min(Math.max(b[i], POW_FLOOR), 1));
            dS[3 * i] += q * cr; dS[3 * i + 1] += q * cg; dS[3 * i + 2] += q * cb;
          }
        }
      }
    }
    if (dlog) return { S: S, dS: dS };
    this._S = S; this._SKey = key;
    return S;
  };

  /* RGBA (4n) of every sample for a material {ambient, diffuse, specular, emission,
   * shininess} (colours as arrays, RGBA where the scene file has 4 entries). */
  Renderer.prototype.shade = function (m, model) {
    model = model || this.model;
    var saved = this.model;
    this.model = model;
    var lin = this._lin && this._linVersion === this._lightsKey() ? this._lin : null;
    if (!lin) { lin = this._lin = this.linear(); this._linVersion = this._lightsKey(); }
    var S = this.specular(m.shininess, model, false);
    this.model = saved;
    var n = this.gb.n, out = new Float64Array(4 * n), A = lin.A, D = lin.D;
    var ke = m.emission || [0, 0, 0], clamp = this.scene.clamp;
    for (var i = 0; i < n; i++) {
      for (var c = 0; c < 3; c++) {
        var v = ke[c] + m.ambient[c] * A[3 * i + c] + m.diffuse[c] * D[3 * i + c] +
                m.specular[c] * S[3 * i + c];
        out[4 * i + c] = clamp ? Math.min(Math.max(v, 0), 1) : v;
      }
      var a = m.diffuse.length > 3 ? m.diffuse[3] : 1;
      out[4 * i + 3] = clamp ? Math.min(Math.max(a, 0), 1) : a;
    }
    return out;
  };

  Renderer.prototype._lightsKey = function () { return JSON.stringify(this.lights); };

  /* io.py's 8-bit sRGB code of a linear value: clip, encode, round. */
  function srgb8(x) {
    x = x < 0 ? 0 : (x > 1 ? 1 : x);
    var e = x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055;
    return Math.round(e * 255);
  }
  /* The same code by binary search in the 255 linear values where it steps up (found by
   * bisection on srgb8 itself, so both agree): no pow per pixel. */
  var STEPS = new Float64Array(256);
  (function () {
    for (var c = 1; c < 256; c++) {
      var lo = 0, hi = 1;
      for (var it = 0; it < 64; it++) { var mid = 0.5 * (lo + hi); if (srgb8(mid) >= c) hi = mid; else lo = mid; }
      STEPS[c] = hi;  // smallest x (to 2^-64) with srgb8(x) >= c
    }
    STEPS[0] = -Infinity;
  })();
  function srgb8Fast(x) {
    var lo = 0, hi = 255;  // largest c with STEPS[c] <= x
    while (lo < hi) { var mid = (lo + hi + 1) >> 1; if (STEPS[mid] <= x) lo = mid; else hi = mid - 1; }
    return lo;
  }

  /* Composite per-sample RGBA into the canvas's ImageData as `phongfit render` writes
   * it (straight alpha over the scene's background); `display` (sRGB RGB 0..255) paints
   * uncovered pixels opaque for the page instead of the transparent background. */
  function toImageData(gb, values, imageData, background, display) {
    var px = gb.width * gb.height, data = imageData.data, spp = gb.spp, i, c;
    if (spp === 1) {  // one sample per covered pixel: no accumulation
      for (var q = 0; q < px; q++) {
        if (display) { data[4 * q] = display[0]; data[4 * q + 1] = display[1]; data[4 * q + 2] = display[2]; data[4 * q + 3] = 255; }
        else { for (c = 0; c < 3; c++) data[4 * q + c] = srgb8Fast(background[c]); data[4 * q + 3] = Math.round(Math.min(Math.max(background[3], 0), 1) * 255); }
      }
      for (i = 0; i < gb.n; i++) {
        var k = gb.pixel[i];
        data[4 * k] = srgb8Fast(values[4 * i]); data[4 * k + 1] = srgb8Fast(values[4 * i + 1]);
        data[4 * k + 2] = srgb8Fast(values[4 * i + 2]);
        data[4 * k + 3] = display ? 255 : Math.round(Math.min(Math.max(values[4 * i + 3], 0), 1) * 255);
      }
      return imageData;
    }
    var acc = new Float64Array(4 * px), wgt = 1 / spp;
    for (i = 0; i < gb.n; i++) {
      var p = gb.pixel[i];
      for (c = 0; c < 4; c++) acc[4 * p + c] += values[4 * i + c] * wgt;
    }
    for (p = 0; p < px; p++) {
      var un = 1 - gb.coverage[p];
      if (display && gb.coverage[p] === 0) {
        data[4 * p] = display[0]; data[4 * p + 1] = display[1]; data[4 * p + 2] = display[2];
        data[4 * p + 3] = 255;
        continue;
      }
      for (c = 0; c < 3; c++) data[4 * p + c] = srgb8Fast(acc[4 * p + c] + un * background[c]);
      var a = acc[4 * p + 3] + un * background[3];
      data[4 * p + 3] = display ? 255 : Math.round(Math.min(Math.max(a, 0), 1) * 255);
    }
    return imageData;
  }

  root.PhongfitShade = {
    decode: decode, safePow: safePow, GBuffer: GBuffer, Renderer: Renderer, srgb8: srgb8,
    srgb8Fast: srgb8Fast,
    toImageData: toImageData, lightTerms: lightTerms
  };
})(typeof window !== 'undefined' ? window : this);
