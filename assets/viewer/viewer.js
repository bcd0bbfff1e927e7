// tkr replay viewer (docs/viewer.md). Everything it needs is in the page:
// three.js and OrbitControls as text (loaded as modules from blob URLs, no
// network), the scene description as JSON (#meta) and the meshes and motion
// as one base64 buffer (#payload). State for tests: #status data-state is
// "loading", "ready" (first frame drawn) or "error"; data-errors counts
// errors seen; data-frame is the frame shown. A hash "#f=0.5" opens paused
// at that fraction of the run.
(async function () {
  "use strict";
  const status = document.getElementById("status");
  let errors = 0;
  const fail = (msg) => {
    errors += 1;
    status.dataset.state = "error";
    status.dataset.errors = String(errors);
    status.textContent = "viewer error: " + msg;
    status.style.display = "block";
  };
  window.addEventListener("error", (e) => fail(e.message || String(e)));
  window.addEventListener("unhandledrejection", (e) => fail(String(e.reason && e.reason.stack || e.reason)));
  const origError = console.error.bind(console);
  console.error = (...a) => { fail(a.map(String).join(" ")); origError(...a); };
  try {
    const text = (id) => document.getElementById(id).textContent;
    const threeUrl = URL.createObjectURL(new Blob([text("three-src")], { type: "text/javascript" }));
    const THREE = await import(threeUrl);
    const orbitSrc = text("orbit-src").replace(/from\s*['"]three['"]/, "from '" + threeUrl + "'");
    const orbitUrl = URL.createObjectURL(new Blob([orbitSrc], { type: "text/javascript" }));
    const { OrbitControls } = await import(orbitUrl);
    const meta = JSON.parse(text("meta"));
    const b64 = atob(text("payload").trim());
    const buf = new Uint8Array(b64.length);
    for (let i = 0; i < b64.length; i++) buf[i] = b64.charCodeAt(i);
    const f32 = (s) => new Float32Array(buf.buffer, s.o, s.n);
    const u32 = (s) => new Uint32Array(buf.buffer, s.o, s.n);
    const u8 = (s) => new Uint8Array(buf.buffer, s.o, s.n);
    const K = meta.frames;
    const times = f32(meta.times);
    const poses = f32(meta.poses);
    const nb = meta.bodies.length;

    // Colour map of pressure and force (the same stops as src/view/html.rs).
    const stops = meta.colormap;
    const cmap = (x) => {
      x = Math.min(1, Math.max(0, x)) * (stops.length - 1);
      const i = Math.min(stops.length - 2, Math.floor(x));
      const t = x - i;
      return [0, 1, 2].map((k) => stops[i][k] * (1 - t) + stops[i + 1][k] * t);
    };
    const lut = [];
    for (let i = 0; i < 256; i++) lut.push(cmap(i / 255));

    // Renderer, scene, camera.
    const host = document.getElementById("view");
    const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(1);
    host.appendChild(renderer.domElement);
    const scene = new THREE.Scene();
    scene.background = new THREE.Color(meta.background);
    const camera = new THREE.PerspectiveCamera(35, 1, 0.001, 50);
    scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.4);
    sun.position.set(1, 2, 1.5);
    scene.add(sun);
    const controls = new OrbitControls(camera, renderer.domElement);
    controls.enableDamping = false;

    // Meshes: each on a group moved by its body's pose.
    const groups = [];
    const contactMeshes = [];
    for (const m of meta.meshes) {
      const g = new THREE.BufferGeometry();
      g.setAttribute("position", new THREE.BufferAttribute(f32(m.positions), 3));
      g.setIndex(new THREE.BufferAttribute(u32(m.indices), 1));
      g.computeVertexNormals();
      const nv = m.positions.n / 3;
      let material;
      if (m.pressure) {
        const col = new Float32Array(nv * 3);
        g.setAttribute("color", new THREE.BufferAttribute(col, 3));
        material = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.7, metalness: 0.0, side: THREE.DoubleSide });
        contactMeshes.push({ g, col, base: m.colour, data: u8(m.pressure), nv });
      } else {
        material = new THREE.MeshStandardMaterial({
          color: new THREE.Color(m.colour[0], m.colour[1], m.colour[2]),
          roughness: m.translucent ? 0.35 : 0.8, metalness: m.translucent ? 0.3 : 0.0,
          transparent: m.translucent, opacity: m.translucent ? 0.45 : 1.0,
          depthWrite: !m.translucent, side: THREE.DoubleSide,
        });
      }
      const mesh = new THREE.Mesh(g, material);
      if (m.translucent) mesh.renderOrder = 1;
      const grp = new THREE.Group();
      grp.matrixAutoUpdate = false;
      grp.add(mesh);
      scene.add(grp);
      groups.push({ grp, body: m.body, mesh, meta: m });
    }

    // Force lines.
    const nl = meta.lines.length;
    const lineData = nl ? f32(meta.lineData) : null;
    let lineGeom = null;
    if (nl) {
      lineGeom = new THREE.BufferGeometry();
      lineGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(nl * 6), 3));
      lineGeom.setAttribute("color", new THREE.BufferAttribute(new Float32Array(nl * 6), 3));
      scene.add(new THREE.LineSegments(lineGeom, new THREE.LineBasicMaterial({ vertexColors: true })));
    }

    const tmpM = new THREE.Matrix4(), tmpQ = new THREE.Quaternion(), tmpP = new THREE.Vector3(), one = new THREE.Vector3(1, 1, 1);
    let current = 0;
    function show(k) {
      k = Math.max(0, Math.min(K - 1, k | 0));
      current = k;
      for (const g of groups) {
        const o = (k * nb + g.body) * 7;
        tmpP.set(poses[o], poses[o + 1], poses[o + 2]);
        tmpQ.set(poses[o + 3], poses[o + 4], poses[o + 5], poses[o + 6]);
        g.grp.matrix.compose(tmpP, tmpQ, one);
        g.grp.matrixWorldNeedsUpdate = true;
      }
      for (const c of contactMeshes) {
        const row = k * c.nv;
        for (let v = 0; v < c.nv; v++) {
          const q = c.data[row + v];
          const rgb = q === 0 ? c.base : lut[q];
          c.col[3 * v] = rgb[0]; c.col[3 * v + 1] = rgb[1]; c.col[3 * v + 2] = rgb[2];
        }
        c.g.attributes.color.needsUpdate = true;
      }
      if (nl) {
        const pos = lineGeom.attributes.position.array, col = lineGeom.attributes.color.array;
        for (let l = 0; l < nl; l++) {
          const o = (k * nl + l) * 7;
          for (let j = 0; j < 6; j++) pos[6 * l + j] = lineData[o + j];
          const c = cmap(meta.forceMax > 0 ? lineData[o + 6] / meta.forceMax : 0);
          for (let e = 0; e < 2; e++) for (let j = 0; j < 3; j++) col[6 * l + 3 * e + j] = c[j];
        }
        lineGeom.attributes.position.needsUpdate = true;
        lineGeom.attributes.color.needsUpdate = true;
        lineGeom.computeBoundingSphere();
      }
      slider.value = String(k);
      const t = times[k];
      timeLabel.textContent = "t = " + t.toFixed(2) + " s  (frame " + (k + 1) + " of " + K + ")";
      drawPlot(k);
      status.dataset.frame = String(k);
    }

    // Camera: framed on the implant parts at the first frame.
    function resetCamera() {
      const box = new THREE.Box3();
      show(current);
      scene.updateMatrixWorld(true);
      for (const g of groups) if (g.meta.focus) box.expandByObject(g.mesh);
      if (box.isEmpty()) for (const g of groups) box.expandByObject(g.mesh);
      const c = box.getCenter(new THREE.Vector3());
      const r = Math.max(1e-3, box.getSize(new THREE.Vector3()).length() * 0.5);
      const dir = new THREE.Vector3(meta.view[0], meta.view[1], meta.view[2]).normalize();
      camera.position.copy(c).addScaledVector(dir, r / Math.sin((camera.fov * Math.PI) / 360) * 1.15);
      camera.near = r / 100; camera.far = r * 200;
      camera.updateProjectionMatrix();
      controls.target.copy(c);
      controls.update();
    }

    // Controls.
    const slider = document.getElementById("slider");
    const timeLabel = document.getElementById("time");
    const playBtn = document.getElementById("play");
    const speedSel = document.getElementById("speed");
    slider.max = String(K - 1);
    let playing = false, playT = 0, lastNow = 0;
    const tEnd = times[K - 1], tStart = times[0];
    function frameAt(t) {
      let lo = 0, hi = K - 1;
      while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (times[mid] <= t) lo = mid; else hi = mid - 1; }
      return lo;
    }
    slider.addEventListener("input", () => { playing = false; playBtn.textContent = "Play"; show(+slider.value); });
    playBtn.addEventListener("click", () => {
      playing = !playing;
      playBtn.textContent = playing ? "Pause" : "Play";
      if (playing) { playT = current >= K - 1 ? tStart : times[current]; lastNow = performance.now(); }
    });
    document.getElementById("reset").addEventListener("click", resetCamera);
    document.getElementById("xray").addEventListener("change", (e) => {
      for (const g of groups) if (g.meta.translucent) {
        g.mesh.material.opacity = e.target.checked ? 0.45 : 1.0;
        g.mesh.material.transparent = e.target.checked;
        g.mesh.material.depthWrite = !e.target.checked;
        g.mesh.material.needsUpdate = true;
      }
    });

    // Colour bar.
    const bar = document.getElementById("colorbar");
    {
      const ctx = bar.getContext("2d");
      const w = bar.width, h = bar.height;
      for (let x = 0; x < w - 60; x++) {
        const c = cmap(x / (w - 61));
        ctx.fillStyle = "rgb(" + c.map((v) => Math.round(255 * Math.pow(v, 1 / 2.2))).join(",") + ")";
        ctx.fillRect(x, 0, 1, h - 14);
      }
      ctx.fillStyle = "#ddd"; ctx.font = "11px sans-serif";
      ctx.fillText("0", 0, h - 2);
      ctx.fillText("top", w - 60 - ctx.measureText("top").width, h - 2);
      ctx.fillText("pressure", w - 55, 10);
      const tops = meta.scales.map((s) => s.name + " \u2265 " + (s.max / 1e6).toFixed(1) + " MPa");
      document.getElementById("forces").textContent = "top of the scale: " + tops.join(", ") +
        (nl ? "; lines: force 0 to " + meta.forceMax.toFixed(0) + " N" : "");
    }

    // Main plot.
    const plot = document.getElementById("plot");
    const px = f32(meta.plot.xs), py = f32(meta.plot.ys);
    const pctx = plot.getContext("2d");
    const sx = meta.plot.x.scale, sy = meta.plot.y.scale;
    let xmin = Infinity, xmax = -Infinity, ymin = Infinity, ymax = -Infinity;
    for (let i = 0; i < px.length; i++) {
      xmin = Math.min(xmin, px[i] * sx); xmax = Math.max(xmax, px[i] * sx);
      ymin = Math.min(ymin, py[i] * sy); ymax = Math.max(ymax, py[i] * sy);
    }
    if (!(xmax > xmin)) { xmax = xmin + 1; }
    if (!(ymax > ymin)) { ymax = ymin + 1; }
    const L = 52, R = 10, T = 22, B = 34;
    const X = (v) => L + ((v - xmin) / (xmax - xmin)) * (plot.width - L - R);
    const Y = (v) => plot.height - B - ((v - ymin) / (ymax - ymin)) * (plot.height - T - B);
    function drawPlot(k) {
      const c = pctx, w = plot.width, h = plot.height;
      c.clearRect(0, 0, w, h);
      c.fillStyle = "#1c1f26"; c.fillRect(0, 0, w, h);
      c.strokeStyle = "#777"; c.lineWidth = 1;
      c.strokeRect(L, T, w - L - R, h - T - B);
      c.fillStyle = "#ccc"; c.font = "11px sans-serif";
      c.fillText(meta.plot.title, L, 14);
      for (const [v, lab] of [[xmin, xmin], [xmax, xmax]]) c.fillText(lab.toPrecision(3), X(v) - 12, h - B + 13);
      for (const v of [ymin, ymax]) c.fillText(v.toPrecision(3), 2, Y(v) + 4);
      c.fillText(meta.plot.x.label, L + (w - L - R) / 2 - 30, h - 6);
      c.save(); c.translate(11, T + (h - T - B) / 2 + 30); c.rotate(-Math.PI / 2); c.fillText(meta.plot.y.label, 0, 0); c.restore();
      c.strokeStyle = "#5fa8ff"; c.lineWidth = 1.5; c.beginPath();
      for (let i = 0; i < px.length; i++) { const x = X(px[i] * sx), y = Y(py[i] * sy); if (i) c.lineTo(x, y); else c.moveTo(x, y); }
      c.stroke();
      const j = meta.plot.frameIndex[k];
      const cx = X(px[j] * sx), cy = Y(py[j] * sy);
      c.strokeStyle = "rgba(255,200,80,0.5)"; c.beginPath(); c.moveTo(cx, T); c.lineTo(cx, h - B); c.stroke();
      c.fillStyle = "#ffc850"; c.beginPath(); c.arc(cx, cy, 4.5, 0, 2 * Math.PI); c.fill();
    }

    function resize() {
      const w = host.clientWidth, h = host.clientHeight;
      renderer.setSize(w, h, false);
      camera.aspect = w / Math.max(1, h);
      camera.updateProjectionMatrix();
    }
    window.addEventListener("resize", resize);
    resize();

    // Start: paused at the hash's fraction, else playing from the start.
    const m = /f=([0-9.]+)/.exec(location.hash);
    const start = m ? Math.round(Math.min(1, Math.max(0, parseFloat(m[1]))) * (K - 1)) : 0;
    show(start);
    resetCamera();
    show(start);
    if (!m) { playing = true; playBtn.textContent = "Pause"; lastNow = performance.now(); playT = tStart; }
    let first = true;
    function loop(now) {
      if (playing) {
        playT += ((now - lastNow) / 1000) * parseFloat(speedSel.value) * meta.playRate;
        if (playT > tEnd) playT = tStart;
        const k = frameAt(playT);
        if (k !== current) show(k);
      }
      lastNow = now;
      controls.update();
      renderer.render(scene, camera);
      if (first) {
        first = false;
        if (errors === 0) {
          status.dataset.state = "ready";
          status.dataset.errors = "0";
          console.log("tkr viewer ready: frame " + current + " of " + K + ", 0 errors");
        }
      }
      requestAnimationFrame(loop);
    }
    requestAnimationFrame(loop);
  } catch (e) {
    fail(String(e && e.stack || e));
  }
})();
