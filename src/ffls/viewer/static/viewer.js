// ffls viewer: relight a capture live in WebGL2 (the Free-form Light Stage, Masselus et al. 2002).
//
// The page computes the weights of the photos from a light map and the capture's light
// directions with the same method as `ffls relight` (ffls/weights.py): every texel of the map
// goes to its nearest light by angle (the angular Voronoi cell, paper section 6), and a photo's
// weight is Σ L·Ω over its cell, per RGB channel, divided by the photo's irradiance; or, with the
// linear filter, each texel is shared among the three lights of its spherical triangle by
// barycentric coordinates.  The image is a grid of tiles, each with its own basis of K_t
// quantised planes (ffls/viewer/basis.py): per tile, the weights (N × 3) times its coefficients
// (N × 3 × (K_t + 1)) give (K_t + 1) × 3 numbers, and one draw per tile sums its planes with them
// in linear light, then applies exposure, tone mapping and the sRGB encoding (IEC 61966-2-1).
"use strict";

(function () {
  const DATA = "data/";
  const TONEMAPS = ["none", "reinhard", "filmic"];
  const state = {
    meta: null, coef: null, maps: {}, map: null, rotate: 0, exposure: 0, tonemap: "none",
    light: null, photo: null, gl: null, progs: {}, tiles: [], dirty: true, busy: false,
  };
  const $ = (id) => document.getElementById(id);

  function setReady(v) { document.documentElement.dataset.ready = v ? "1" : "0"; }

  function fail(message) {
    setReady(false);
    document.documentElement.dataset.error = message;
    const el = $("ffls-error");
    if (el) { el.textContent = message; el.hidden = false; }
    throw new Error(message);
  }

  async function fetchBytes(path, gz) {
    const resp = await fetch(DATA + path);
    if (!resp.ok) fail(`cannot load ${path}: HTTP ${resp.status}`);
    if (!gz) return resp.arrayBuffer();
    const stream = resp.body.pipeThrough(new DecompressionStream("gzip"));
    return new Response(stream).arrayBuffer();
  }

  // ------------------------------------------------------------------------------------------
  // Weights (ffls/weights.py, ffls/envmap.py, docs/conventions.md)
  // ------------------------------------------------------------------------------------------

  // The domain texels of an h × w lat-long map: unit direction d = (sin θ cos φ, −sin θ sin φ,
  // cos θ) with θ = π(r + ½)/h, φ = 2π(c + ½)/w; exact solid angle 2π/w (cos θ_r − cos θ_r+1);
  // the upper domain is z > 0, a texel centred on the horizon counting half.  Returns the
  // directions (3M), L·Ω per channel (3M) and the rows kept (their θ and first texel).
  function domainTexels(pixels, h, w, domain) {
    const dirs = [], lw = [], rows = [];
    const cosPhi = new Float64Array(w), sinPhi = new Float64Array(w);
    for (let c = 0; c < w; c++) {
      const phi = 2 * Math.PI * ((c + 0.5) / w);
      cosPhi[c] = Math.cos(phi); sinPhi[c] = Math.sin(phi);
    }
    for (let r = 0; r < h; r++) {
      const theta = Math.PI * ((r + 0.5) / h);
      const z = Math.cos(theta), s = Math.sin(theta);
      let frac = 1;
      if (domain === "upper") frac = Math.abs(z) <= 1e-12 ? 0.5 : (z > 0 ? 1 : 0);
      if (frac === 0) continue;
      const omega = (2 * Math.PI / w) * (Math.cos(Math.PI * r / h) - Math.cos(Math.PI * (r + 1) / h)) * frac;
      rows.push({ theta, start: dirs.length / 3, count: w });
      for (let c = 0; c < w; c++) {
        const i = 3 * (r * w + c);
        dirs.push(s * cosPhi[c], -s * sinPhi[c], z);
        lw.push(pixels[i] * omega, pixels[i + 1] * omega, pixels[i + 2] * omega);
      }
    }
    return { dirs: Float64Array.from(dirs), lw: Float64Array.from(lw), m: dirs.length / 3, rows };
  }

  // Along one row of texels (polar angle θ) the dot product of the texel direction with light i
  // is f_i(φ) = a_i cos(φ − α_i) + b_i, a_i = sin θ sin θ_i, b_i = cos θ cos θ_i, α_i = −azimuth
  // of the light (the lat-long φ runs clockwise seen from above, docs/conventions.md).  The
  // nearest light is the upper envelope of these N sinusoids: a few arcs [β_k, β_k+1) each
  // owned by one light.  Found once per map by walking φ from 0 to 2π: from the current owner,
  // the next breakpoint is the first φ where some f_j rises above it (f_j − f_i = R cos(φ − γ) + C
  // has its positive arc at γ ± acos(−C/R)), and the new owner is the argmax just after it.
  function rowEnvelope(theta, lights) {
    const n = lights.length / 3, st = Math.sin(theta), ct = Math.cos(theta);
    const ax = new Float64Array(n), ay = new Float64Array(n), b = new Float64Array(n);
    for (let i = 0; i < n; i++) {
      const x = lights[3 * i], y = lights[3 * i + 1], z = lights[3 * i + 2];
      // a_i cos(φ − α_i) = ax_i cos φ + ay_i sin φ with α_i = −atan2(y, x), a_i = st·hypot(x, y)
      ax[i] = st * x; ay[i] = -st * y; b[i] = ct * z;
    }
    const f = (i, phi) => ax[i] * Math.cos(phi) + ay[i] * Math.sin(phi) + b[i];
    const argmaxAt = (phi) => {
      let best = -Infinity, arg = 0;
      for (let i = 0; i < n; i++) { const v = f(i, phi); if (v > best) { best = v; arg = i; } }
      return arg;
    };
    const TWO_PI = 2 * Math.PI, breaks = [0], owners = [argmaxAt(0)];
    let phi0 = 0, cur = owners[0];
    for (let guard = 0; guard < 8 * n + 16; guard++) {
      let next = TWO_PI;
      for (let j = 0; j < n; j++) {
        if (j === cur) continue;
        const A = ax[j] - ax[cur], B = ay[j] - ay[cur], C = b[j] - b[cur], R = Math.hypot(A, B);
        if (R < 1e-300 || -C / R >= 1) continue;  // never rises above the owner
        if (-C / R <= -1) continue;               // "always above": only by rounding at a tie
        const gamma = Math.atan2(B, A), delta = Math.acos(-C / R);
        let entry = gamma - delta;
        entry += TWO_PI * Math.ceil((phi0 + 1e-12 - entry) / TWO_PI);
        if (entry < next) next = entry;
      }
      if (next >= TWO_PI) break;
      const owner = argmaxAt(next + 1e-10);
      phi0 = next;
      if (owner === cur) continue;
      cur = owner; breaks.push(next); owners.push(owner);
    }
    breaks.push(TWO_PI);
    return { breaks: Float64Array.from(breaks), owners: Int32Array.from(owners) };
  }

  // Voronoi weights (N × 3) of a map turned by `deg` about +z.  Turning the map by ρ moves the
  // texel at φ to the envelope's φ − ρ, so each arc [β_k, β_k+1) of a row takes the texels whose
  // centres 2π(c + ½)/w lie in [β_k + ρ, β_k+1 + ρ): a difference of the row's prefix sums of
  // L·Ω.  Per frame that is a few operations per arc, not per texel.
  function voronoiWeights(tex, lights, deg) {
    const n = lights.length / 3, w = new Float64Array(3 * n), TWO_PI = 2 * Math.PI;
    if (!tex.envelopes) tex.envelopes = tex.rows.map((row) => rowEnvelope(row.theta, lights));
    if (!tex.cum) {
      tex.cum = tex.rows.map((row) => {
        const cum = new Float64Array(3 * (row.count + 1));
        for (let c = 0; c < row.count; c++)
          for (let ch = 0; ch < 3; ch++) cum[3 * (c + 1) + ch] = cum[3 * c + ch] + tex.lw[3 * (row.start + c) + ch];
        return cum;
      });
    }
    const rho = ((deg % 360) + 360) % 360 * Math.PI / 180;
    for (let r = 0; r < tex.rows.length; r++) {
      const W = tex.rows[r].count, cum = tex.cum[r], { breaks, owners } = tex.envelopes[r];
      const at = (c, ch) => {  // Σ of texels 0 … c−1 of the row repeated around the circle
        const turns = Math.floor(c / W), k = c - turns * W;
        return cum[3 * k + ch] + turns * cum[3 * W + ch];
      };
      let c0 = Math.ceil((breaks[0] + rho) * W / TWO_PI - 0.5);
      for (let k = 0; k < owners.length; k++) {
        const c1 = Math.ceil((breaks[k + 1] + rho) * W / TWO_PI - 0.5);
        if (c1 > c0) {
          const i = owners[k];
          for (let ch = 0; ch < 3; ch++) w[3 * i + ch] += at(c1, ch) - at(c0, ch);
        }
        c0 = c1;
      }
    }
    return w;
  }

  // Which lights share direction d (stage frame) and how much (ffls.weights.interpolation_weights):
  // the facet of the hull the ray leaves through (the largest gauge·d), its barycentric
  // coordinates clipped at 0, helpers take nothing, an all-helper triangle goes to the nearest
  // light.
  function shares(tri, dx, dy, dz, lights) {
    const g = tri.gauge;
    let best = -Infinity, arg = 0;
    for (let k = 0; k < g.length; k += 3) {
      const v = g[k] * dx + g[k + 1] * dy + g[k + 2] * dz;
      if (v > best) { best = v; arg = k / 3; }
    }
    return facetShares(tri, arg, dx, dy, dz, lights);
  }

  function facetShares(tri, facet, dx, dy, dz, lights) {
    const f = tri.simplices, inv = tri.inverse, o = 9 * facet, nl = tri.n_lights;
    const out = [0, 0, 0], idx = [f[3 * facet], f[3 * facet + 1], f[3 * facet + 2]];
    let total = 0;
    for (let r = 0; r < 3; r++) {
      let lam = inv[o + 3 * r] * dx + inv[o + 3 * r + 1] * dy + inv[o + 3 * r + 2] * dz;
      if (!(lam > 0) || idx[r] >= nl) lam = 0;
      out[r] = lam; total += lam;
    }
    if (total <= 0) return [[nearestLight(lights, dx, dy, dz)], [1]];
    return [idx, out.map((v) => v / total)];
  }

  function nearestLight(lights, dx, dy, dz) {
    let best = -Infinity, arg = 0;
    for (let i = 0; i < lights.length / 3; i++) {
      const dot = lights[3 * i] * dx + lights[3 * i + 1] * dy + lights[3 * i + 2] * dz;
      if (dot > best) { best = dot; arg = i; }
    }
    return arg;
  }

  // Linear-filter weights of a map turned by `deg`.  The facet a texel's ray leaves through is
  // the largest gauge·d, an upper envelope of sinusoids along each row exactly like the nearest
  // light (`rowEnvelope` on the facets' gauge vectors), so the facet comes from the row's arcs;
  // only the barycentric shares are computed per texel.
  function linearWeights(tex, tri, lights, deg) {
    const n = lights.length / 3, w = new Float64Array(3 * n), d = tex.dirs, lw = tex.lw;
    const t = deg * Math.PI / 180, c = Math.cos(t), s = Math.sin(t), TWO_PI = 2 * Math.PI;
    if (!tex.facetEnvelopes) tex.facetEnvelopes = tex.rows.map((row) => rowEnvelope(row.theta, tri.gauge));
    const rho = ((deg % 360) + 360) % 360 * Math.PI / 180;
    for (let r = 0; r < tex.rows.length; r++) {
      const row = tex.rows[r], W = row.count, { breaks, owners } = tex.facetEnvelopes[r];
      let c0 = Math.ceil((breaks[0] + rho) * W / TWO_PI - 0.5);
      for (let k = 0; k < owners.length; k++) {
        const c1 = Math.ceil((breaks[k + 1] + rho) * W / TWO_PI - 0.5);
        for (let cc = c0; cc < c1; cc++) {
          const j = row.start + (((cc % W) + W) % W), x = d[3 * j], y = d[3 * j + 1];
          const [idx, sh] = facetShares(tri, owners[k], c * x - s * y, s * x + c * y, d[3 * j + 2], lights);
          for (let q = 0; q < idx.length; q++) {
            if (sh[q] === 0) continue;
            const i = idx[q];
            w[3 * i] += sh[q] * lw[3 * j]; w[3 * i + 1] += sh[q] * lw[3 * j + 1];
            w[3 * i + 2] += sh[q] * lw[3 * j + 2];
          }
        }
        c0 = c1;
      }
    }
    return w;
  }

  // A distant white light of unit irradiance from `dir`: the nearest photo (voronoi) or the
  // three around it (linear), as `ffls relight --direction`.
  function singleLightWeights(meta, dir) {
    const lights = meta.lightsFlat, n = lights.length / 3, w = new Float64Array(3 * n);
    const len = Math.hypot(dir[0], dir[1], dir[2]) || 1;
    const [dx, dy, dz] = [dir[0] / len, dir[1] / len, dir[2] / len];
    let idx = [nearestLight(lights, dx, dy, dz)], sh = [1];
    if (meta.filter === "linear") [idx, sh] = shares(meta.tri, dx, dy, dz, lights);
    for (let r = 0; r < idx.length; r++) for (let ch = 0; ch < 3; ch++) w[3 * idx[r] + ch] += sh[r];
    return w;
  }

  function divideIrradiance(meta, w) {
    if (!meta.irradiance) return w;
    for (let i = 0; i < meta.irradiance.length; i++)
      for (let ch = 0; ch < 3; ch++) w[3 * i + ch] /= meta.irradiance[i];
    return w;
  }

  function currentWeights() {
    const meta = state.meta;
    let w;
    if (state.light) {
      w = singleLightWeights(meta, state.light);
    } else {
      const tex = state.maps[state.map].tex;
      w = meta.filter === "linear"
        ? linearWeights(tex, meta.tri, meta.lightsFlat, state.rotate)
        : voronoiWeights(tex, meta.lightsFlat, state.rotate);
    }
    return divideIrradiance(meta, w);
  }

  // ------------------------------------------------------------------------------------------
  // WebGL2: a tiled basis, one draw per tile (ffls/viewer/basis.py)
  // ------------------------------------------------------------------------------------------

  const VERTEX = `#version 300 es
layout(location = 0) in vec2 pos;
void main() { gl_Position = vec4(pos, 0.0, 1.0); }`;

  // The program of a tile with `groups` blocks of four planes: each block is one texel fetch
  // (RGBA8, the codes ÷ 255; RGBA16UI, the codes) times a mat4x3 of RGB coefficients — the
  // coefficients carry the exposure gain and the codes' unit, so the shader is a sum, the tone
  // map (fixed per program: a uniform branch costs as much as the sum on a software rasteriser)
  // and the sRGB encoding.  Every array index is a constant.
  function fragmentSource(groups, bits, tonemap, rows) {
    const sampler = bits === 16 ? "usampler2DArray" : "sampler2DArray";
    const fetch = (l) => {
      const t = `texelFetch(planes, ivec3(p + org[${l}].xy, org[${l}].z), 0)`;
      return bits === 16 ? `vec4(${t})` : t;
    };
    let sum = "";
    for (let l = 0; l < groups; l++) sum += `  s += coef[${l}] * ${fetch(l)};\n`;
    const decl = groups ? `uniform highp ${sampler} planes;
uniform mat4x3 coef[${groups}];  // column j of block l: the RGB coefficient of plane 4l + j
uniform ivec3 org[${groups}];    // block l: (column, row) offset from the image pixel, slice
` : "";
    const tone = { none: "", reinhard: "  x = x / (1.0 + x);\n",
      filmic: "  x = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14);\n" }[tonemap];
    return `#version 300 es
precision highp float;
precision highp int;
${decl}uniform vec3 base;  // the constant term
out vec4 color;
vec3 srgb(vec3 v) {
  v = clamp(v, 0.0, 1.0);
  return mix(12.92 * v, 1.055 * pow(v, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), v));
}
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);
  p.y = ${rows - 1} - p.y;  // row 0 of the image is its top
  vec3 s = base;
${sum}  vec3 x = max(s, 0.0);
${tone}  color = vec4(srgb(x), 1.0);
}`;
  }

  function compile(gl, type, src) {
    const sh = gl.createShader(type);
    gl.shaderSource(sh, src);
    gl.compileShader(sh);
    if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) fail("shader: " + gl.getShaderInfoLog(sh));
    return sh;
  }

  // Programs made when first needed, one per (blocks, tone map).
  function program(groups, tonemap) {
    const key = `${groups}:${tonemap}`;
    if (state.progs[key]) return state.progs[key];
    const gl = state.gl, meta = state.meta, prog = gl.createProgram();
    gl.attachShader(prog, state.vertex);
    gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER,
      fragmentSource(groups, meta.bits, tonemap, meta.height)));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) fail("link: " + gl.getProgramInfoLog(prog));
    gl.useProgram(prog);
    if (groups) gl.uniform1i(gl.getUniformLocation(prog, "planes"), 0);
    const p = { prog, coef: gl.getUniformLocation(prog, "coef"),
      org: gl.getUniformLocation(prog, "org"), base: gl.getUniformLocation(prog, "base") };
    state.progs[key] = p;
    state.current = null;
    return p;
  }

  // Tile t's blocks in the texture array: block b is in slice b / (rows·cols), grid cell
  // ((b / cols) mod rows, b mod cols) of tile-sized cells (basis.blocks).
  function prepareTiles(meta) {
    const [rows, cols] = meta.grid, [th, tw] = meta.tile_size, cells = rows * cols;
    return meta.tiles.map((t) => {
      const groups = Math.ceil(t.planes / 4), org = new Int32Array(3 * Math.max(groups, 1));
      for (let g = 0; g < groups; g++) {
        const b = t.block + g;
        org[3 * g] = (b % cols) * tw - t.x;
        org[3 * g + 1] = (Math.floor(b / cols) % rows) * th - t.y;
        org[3 * g + 2] = Math.floor(b / cells);
      }
      return { ...t, groups, org, m: new Float32Array(12 * Math.max(groups, 1)),
        a: new Float64Array(3 * (t.planes + 1)),
        scissor: [t.x, meta.height - t.y - t.height, t.width, t.height] };
    }).sort((p, q) => p.groups - q.groups);  // fewer program changes
  }

  function setupGL(meta, planes) {
    const canvas = $("ffls-canvas");
    canvas.width = meta.width; canvas.height = meta.height;
    const gl = canvas.getContext("webgl2", {
      preserveDrawingBuffer: true, antialias: false, alpha: false, depth: false,
      premultipliedAlpha: false,
    });
    if (!gl) fail("this browser has no WebGL2");
    state.gl = gl; state.progs = {};
    state.vertex = compile(gl, gl.VERTEX_SHADER, VERTEX);
    const buf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buf);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 3, -1, -1, 3]), gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 2, gl.FLOAT, false, 0, 0);
    const tex = gl.createTexture();
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_2D_ARRAY, tex);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D_ARRAY, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    const [rows, cols] = meta.grid, [th, tw] = meta.tile_size;
    if (meta.bits === 16) {
      // little-endian words, as written by the export (typed arrays use the machine's order)
      if (new Uint8Array(new Uint16Array([1]).buffer)[0] !== 1) fail("a big-endian machine");
      gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGBA16UI, cols * tw, rows * th, meta.slices, 0,
        gl.RGBA_INTEGER, gl.UNSIGNED_SHORT, new Uint16Array(planes));
    } else {
      gl.texImage3D(gl.TEXTURE_2D_ARRAY, 0, gl.RGBA8, cols * tw, rows * th, meta.slices, 0,
        gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(planes));
    }
    gl.viewport(0, 0, meta.width, meta.height);
    gl.enable(gl.SCISSOR_TEST);
    state.tiles = prepareTiles(meta);
  }

  // Per tile, a_jc = Σ_i w_ic C[i, c, j] (j = 0 the constant term, then the planes).
  function tileCoefficients(w) {
    const C = state.coef, n = w.length / 3;
    for (const t of state.tiles) {
      const K1 = t.planes + 1, a = t.a;
      a.fill(0);
      for (let i = 0; i < n; i++) {
        for (let ch = 0; ch < 3; ch++) {
          const wi = w[3 * i + ch];
          if (wi === 0) continue;
          const row = t.coefficients + (3 * i + ch) * K1;
          for (let j = 0; j < K1; j++) a[3 * j + ch] += wi * C[row + j];
        }
      }
    }
  }

  // Draw every tile: its coefficients times the exposure gain (and 255 for RGBA8, which the
  // shader reads as code ÷ 255) as uniforms, the tile's scissor box, one triangle.
  function drawTiles() {
    const gl = state.gl, gain = Math.pow(2, state.exposure);
    const unit = gain * (state.meta.bits === 16 ? 1 : 255);
    let cur = null;
    for (const t of state.tiles) {
      const p = program(t.groups, state.tonemap);
      if (p !== cur) { gl.useProgram(p.prog); cur = p; }
      const a = t.a, m = t.m;
      for (let k = 0; k < t.planes; k++)
        for (let ch = 0; ch < 3; ch++) m[3 * k + ch] = a[3 * (k + 1) + ch] * unit;
      if (t.groups) {
        gl.uniformMatrix4x3fv(p.coef, false, m);
        gl.uniform3iv(p.org, t.org);
      }
      gl.uniform3f(p.base, a[0] * gain, a[1] * gain, a[2] * gain);
      gl.scissor(t.scissor[0], t.scissor[1], t.scissor[2], t.scissor[3]);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
  }

  const pixel = new Uint8Array(4);

  // One finished frame: weights, coefficients, draw, and a 1-pixel read so that the GPU work is
  // done before the frame counts.  Returns the milliseconds of (weights, coefficients, draw).
  function drawFrame() {
    const t0 = performance.now();
    const w = currentWeights();
    const t1 = performance.now();
    tileCoefficients(w);
    const t2 = performance.now();
    drawTiles();
    const gl = state.gl;
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel);
    return [t1 - t0, t2 - t1, performance.now() - t2];
  }

  // ------------------------------------------------------------------------------------------
  // Parameters, URL, controls
  // ------------------------------------------------------------------------------------------

  async function ensureMap(name) {
    const meta = state.meta, entry = meta.maps.find((m) => m.name === name);
    if (!entry) fail(`no map named "${name}" (maps: ${meta.maps.map((m) => m.name).join(", ")})`);
    if (!state.maps[name]) {
      const px = new Float32Array(await fetchBytes(entry.file, true));
      if (px.length !== entry.width * entry.height * 3) fail(`map ${name}: wrong size`);
      state.maps[name] = { entry, tex: domainTexels(px, entry.height, entry.width, meta.domain) };
    }
  }

  function parseLight(text) {
    const v = text.split(",").map(Number);
    if (v.length !== 3 || !v.every(Number.isFinite) || Math.hypot(...v) === 0)
      fail(`light must be X,Y,Z (stage frame), got "${text}"`);
    return v;
  }

  function writeURL() {
    const q = new URLSearchParams();
    if (state.light) q.set("light", state.light.map((v) => +v.toFixed(4)).join(","));
    else { q.set("map", state.map); q.set("rotate", String(+state.rotate.toFixed(2))); }
    q.set("exposure", String(state.exposure));
    if (state.tonemap !== "none") q.set("tonemap", state.tonemap);
    history.replaceState(null, "", "?" + q.toString());
  }

  async function setParams(p) {
    setReady(false);
    if (p.map !== undefined) { await ensureMap(p.map); state.map = p.map; state.light = null; }
    if (p.rotate !== undefined) state.rotate = Number(p.rotate);
    if (p.exposure !== undefined) state.exposure = Number(p.exposure);
    if (p.tonemap !== undefined) {
      if (!TONEMAPS.includes(p.tonemap)) fail(`tone map must be one of ${TONEMAPS.join(", ")}`);
      state.tonemap = p.tonemap;
    }
    if (p.light !== undefined) state.light = p.light === null ? null
      : (typeof p.light === "string" ? parseLight(p.light) : p.light);
    request();
  }

  function request() { state.dirty = true; setReady(false); requestAnimationFrame(tick); }

  function tick() {
    if (!state.dirty) return;
    state.dirty = false;
    drawFrame();
    syncControls();
    writeURL();
    if (!state.dirty) setReady(true);
  }

  function syncControls() {
    $("exposure").value = state.exposure;
    $("exposure-value").textContent = `${state.exposure >= 0 ? "+" : ""}${(+state.exposure).toFixed(1)} EV`;
    $("tonemap").value = state.tonemap;
    $("rotate-value").textContent = `${(((state.rotate % 360) + 360) % 360).toFixed(0)}°`;
    for (const el of document.querySelectorAll(".map")) el.classList.toggle("on", !state.light && el.dataset.name === state.map);
    const mode = state.light ? "light" : "map";
    $("mode-map").classList.toggle("on", mode === "map");
    $("mode-light").classList.toggle("on", mode === "light");
    if (state.light) {
      const [x, y, z] = state.light, len = Math.hypot(x, y, z);
      const theta = Math.acos(Math.min(Math.max(z / len, -1), 1)) * 180 / Math.PI;
      const phi = ((Math.atan2(y, x) * 180 / Math.PI) + 360) % 360;
      $("light-value").textContent = `(${[x, y, z].map((v) => (v / len).toFixed(3)).join(", ")})  θ ${theta.toFixed(1)}°  φ ${phi.toFixed(1)}°`;
    } else $("light-value").textContent = "—";
    drawHemisphere();
  }

  // The equal-area disc of docs/conventions.md: a = stage +y, b = stage −x, r = sqrt(1 − cos θ).
  function toDisc(d) {
    const len = Math.hypot(d[0], d[1], d[2]);
    const x = d[0] / len, y = d[1] / len, z = d[2] / len;
    const r = Math.sqrt(Math.min(Math.max(1 - z, 0), 1)), h = Math.hypot(x, y);
    const k = h > 0 ? r / h : 0;
    return [y * k, -x * k];
  }

  function fromDisc(a, b) {
    const r2 = Math.min(a * a + b * b, 1), k = Math.sqrt(Math.max(2 - r2, 0));
    return [-b * k, a * k, 1 - r2];
  }

  let hemiImage = null;

  function drawHemisphere() {
    const cv = $("hemisphere"), ctx = cv.getContext("2d"), s = cv.width;
    ctx.clearRect(0, 0, s, s);
    if (hemiImage) ctx.drawImage(hemiImage, 0, 0, s, s);
    const meta = state.meta, L = meta.lightsFlat, sel = state.photo;
    for (let i = 0; i < L.length / 3; i++) {
      const [a, b] = toDisc([L[3 * i], L[3 * i + 1], L[3 * i + 2]]);
      ctx.fillStyle = i === sel ? "#ffd23f" : "#e8413c";
      ctx.beginPath();
      ctx.arc((a + 1) / 2 * s, (1 - b) / 2 * s, i === sel ? 4 : 2.2, 0, 2 * Math.PI);
      ctx.fill();
    }
    if (state.light) {
      const [a, b] = toDisc(state.light);
      ctx.strokeStyle = "#3fd2ff"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc((a + 1) / 2 * s, (1 - b) / 2 * s, 7, 0, 2 * Math.PI); ctx.stroke();
    }
  }

  function buildControls() {
    const meta = state.meta, list = $("maps");
    for (const m of meta.maps) {
      const b = document.createElement("button");
      b.className = "map"; b.dataset.name = m.name; b.title = m.source;
      b.innerHTML = `<img alt="" src="${DATA + m.thumbnail}"><span></span>`;
      b.querySelector("span").textContent = m.name;
      b.addEventListener("click", () => setParams({ map: m.name }));
      list.appendChild(b);
    }
    $("exposure").addEventListener("input", (e) => setParams({ exposure: e.target.value }));
    $("tonemap").addEventListener("change", (e) => setParams({ tonemap: e.target.value }));
    $("mode-map").addEventListener("click", () => setParams({ light: null }));
    $("mode-light").addEventListener("click", () => setParams({ light: state.light || [0, 0, 1] }));
    const canvas = $("ffls-canvas");
    let drag = null;
    canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, state.rotate]; canvas.setPointerCapture(e.pointerId); });
    canvas.addEventListener("pointermove", (e) => {
      if (!drag || state.light) return;
      state.rotate = drag[1] + (e.clientX - drag[0]) * 360 / canvas.clientWidth;
      request();
    });
    canvas.addEventListener("pointerup", () => { drag = null; });
    const hemi = $("hemisphere");
    let hdrag = false;
    const pick = (e) => {
      const r = hemi.getBoundingClientRect();
      const a = ((e.clientX - r.left) / r.width) * 2 - 1, b = 1 - ((e.clientY - r.top) / r.height) * 2;
      const len = Math.hypot(a, b), k = len > 1 ? 1 / len : 1;
      state.light = fromDisc(a * k, b * k); request();
    };
    hemi.addEventListener("pointerdown", (e) => { hdrag = true; hemi.setPointerCapture(e.pointerId); pick(e); });
    hemi.addEventListener("pointermove", (e) => { if (hdrag) pick(e); });
    hemi.addEventListener("pointerup", () => { hdrag = false; });
    const sel = $("photo");
    meta.photos.forEach((p, i) => {
      const o = document.createElement("option");
      o.value = String(i); o.textContent = p.name; sel.appendChild(o);
    });
    sel.addEventListener("change", () => comparePhoto(sel.value === "" ? null : Number(sel.value)));
  }

  // Compare with a photo: the photo (÷ its irradiance) beside the capture relit for its light.
  function comparePhoto(i) {
    const img = $("photo-image");
    state.photo = i;
    if (i === null) { img.hidden = true; drawHemisphere(); return; }
    img.src = DATA + state.meta.photos[i].file; img.hidden = false;
    const L = state.meta.lightsFlat;
    setParams({ light: [L[3 * i], L[3 * i + 1], L[3 * i + 2]] });
  }

  // ------------------------------------------------------------------------------------------
  // Start
  // ------------------------------------------------------------------------------------------

  async function main() {
    setReady(false);
    const t0 = performance.now();
    const resp = await fetch(DATA + "viewer.json");
    if (!resp.ok) fail(`cannot load viewer.json: HTTP ${resp.status}`);
    const meta = await resp.json();
    if (meta.format !== "ffls-viewer" || meta.version !== 2)
      fail(`this page reads ffls-viewer exports of version 2, not ${meta.format} ${meta.version}`);
    meta.lightsFlat = Float64Array.from(meta.lights.flat());
    if (meta.triangulation) {
      const t = meta.triangulation;
      meta.tri = { n_lights: t.n_lights, simplices: Int32Array.from(t.simplices.flat()),
        gauge: Float64Array.from(t.gauge.flat()), inverse: Float64Array.from(t.inverse.flat()) };
    }
    state.meta = meta;
    const [planes, coef] = await Promise.all([
      fetchBytes(meta.planes, true), fetchBytes(meta.coefficients, true)]);
    state.coef = new Float32Array(coef);
    setupGL(meta, planes);
    hemiImage = new Image();
    hemiImage.onload = drawHemisphere;
    hemiImage.src = DATA + meta.hemisphere;
    buildControls();
    const q = new URLSearchParams(location.search);
    const p = { map: q.get("map") || meta.maps[0].name };
    await ensureMap(p.map);
    state.map = p.map;
    if (q.has("rotate")) p.rotate = q.get("rotate");
    if (q.has("exposure")) p.exposure = q.get("exposure");
    if (q.has("tonemap")) p.tonemap = q.get("tonemap");
    if (q.has("light")) p.light = q.get("light");
    for (const k of ["rotate", "exposure"]) if (p[k] !== undefined && !Number.isFinite(Number(p[k]))) fail(`${k} must be a number`);
    $("info").textContent = `${meta.capture}: ${meta.lights.length} photos, ${meta.width}×${meta.height}, ${meta.components} planes a pixel (${meta.bits} bit) in ${meta.tiles.length} tiles, filter ${meta.filter}`;
    window.ffls.startMs = performance.now() - t0;
    await setParams(p);
  }

  // For tests and benchmarks: set parameters, read the weights, time frames while turning.
  window.ffls = {
    setParams,
    weights: () => Array.from(currentWeights()),
    state: () => ({ map: state.map, rotate: state.rotate, exposure: state.exposure, tonemap: state.tonemap, light: state.light }),
    // Turn the map by `step` degrees per frame for `frames` finished frames.
    bench(frames, step) {
      let wms = 0, cms = 0, dms = 0;
      const t0 = performance.now();
      for (let f = 0; f < frames; f++) {
        state.rotate += step;
        const [a, b, c] = drawFrame();
        wms += a; cms += b; dms += c;
      }
      const total = performance.now() - t0;
      return { fps: 1000 * frames / total, weights_ms: wms / frames, coef_ms: cms / frames,
        draw_ms: dms / frames };
    },
  };

  main().catch((e) => { document.documentElement.dataset.error = String(e.message || e); });
})();
