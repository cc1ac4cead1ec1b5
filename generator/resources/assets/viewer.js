/* Interlock puzzle viewer: orbit / zoom / pan, explode slider, step-by-step disassembly, picking,
 * piece numbers in the scene, an axis triad, a camera that refits the exploded layout.
 * Reads the JSON in <script id="puzzle-data">; needs THREE and THREE.OrbitControls (r147, inlined).
 * Exposes window.interlock for scripted checks (state, pickablePoint, labels, framing). */
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("puzzle-data").textContent);

  function decode(b64, Type) {
    const bin = atob(b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return new Type(bytes.buffer);
  }

  const canvas = document.getElementById("view");
  const renderer = new THREE.WebGLRenderer({ canvas: canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setClearColor(0xffffff, 1);
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(35, 1, data.size / 100, data.size * 100);
  camera.up.set(0, 0, 1);
  scene.add(camera);
  scene.add(new THREE.AmbientLight(0xffffff, 0.42));
  const key = new THREE.DirectionalLight(0xffffff, 0.5);
  key.position.set(-0.6, 1.0, 1.4);
  camera.add(key);
  const fill = new THREE.DirectionalLight(0xffffff, 0.22);
  fill.position.set(1.0, -0.3, 0.6);
  camera.add(fill);

  const center = new THREE.Vector3().fromArray(data.center);
  const view = new THREE.Vector3().fromArray(data.view).normalize();
  function homeCamera() {
    // the bounding sphere of the assembly fills three quarters of the view height
    const distance = 1.35 * data.radius / Math.sin((camera.fov / 2) * Math.PI / 180);
    camera.position.copy(center).addScaledVector(view, distance);
    camera.lookAt(center);
  }
  homeCamera();
  const controls = new THREE.OrbitControls(camera, canvas);
  controls.target.copy(center);
  controls.enableDamping = false;
  controls.update();
  const FIT_MARGIN = 1.12; // the fitted layout keeps this much room around it
  let dirty = true; // draw only when something changed: cheap on laptops and software GL
  controls.addEventListener("change", function () { dirty = true; });

  // Pieces, in removal order of data.pieces; rank = position in data.steps (last piece: none).
  const rank = {};
  data.steps.forEach(function (s, i) { rank[s.piece] = i; });
  const pieces = data.pieces.map(function (p) {
    let geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.BufferAttribute(decode(p.positions, Float32Array), 3));
    geometry.setIndex(new THREE.BufferAttribute(decode(p.index, Uint32Array), 1));
    const edges = new THREE.EdgesGeometry(geometry, 30);
    geometry = geometry.toNonIndexed();
    geometry.computeVertexNormals(); // per face, since no vertex is shared any more: flat shading
    const material = new THREE.MeshPhongMaterial({
      color: new THREE.Color(p.color), specular: 0x000000, shininess: 1,
      polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1,
    });
    const mesh = new THREE.Mesh(geometry, material);
    mesh.userData.id = p.id;
    geometry.computeBoundingBox();
    const isKey = p.id === data.key;
    const lines = new THREE.LineSegments(edges, new THREE.LineBasicMaterial({ color: isKey ? 0x000000 : 0x26262b }));
    const group = new THREE.Group();
    group.add(mesh);
    group.add(lines);
    scene.add(group);
    return {
      info: p, mesh: mesh, group: group, enabled: true,
      explode: new THREE.Vector3().fromArray(p.explode), slide: new THREE.Vector3().fromArray(p.slide),
      rank: rank[p.id] === undefined ? null : rank[p.id], anchor: new THREE.Vector3().fromArray(p.anchor),
      box: geometry.boundingBox.clone(),
    };
  });
  const byId = {};
  pieces.forEach(function (p) { byId[p.info.id] = p; });

  // Piece numbers: one label per piece over the canvas, pinned to a point inside the piece (data anchor,
  // moved with the piece); faded when another piece is in front of that point, hidden with the piece.
  const labelLayer = document.getElementById("labels");
  pieces.forEach(function (p) {
    const div = document.createElement("div");
    div.className = "piece-label";
    div.dataset.piece = p.info.id;
    div.textContent = String(p.info.id) + (p.info.id === data.key ? " key" : "");
    div.style.borderColor = p.info.color;
    labelLayer.appendChild(div);
    p.label = div;
  });
  const numbersBox = document.getElementById("numbers");
  numbersBox.addEventListener("change", function () { dirty = true; });

  // Axis triad: x, y, z arrows of the puzzle frame (z up) in the lower left corner, turning with the camera.
  const AXES_PX = 96;
  const axesScene = new THREE.Scene();
  const axesCamera = new THREE.OrthographicCamera(-1.3, 1.3, 1.3, -1.3, 0.1, 10);
  axesCamera.up.set(0, 0, 1);
  const axisColors = [0xc71f1f, 0x1a851a, 0x1f47cc];
  const axisTips = [];
  const axisLabels = document.getElementById("axes-labels");
  ["x", "y", "z"].forEach(function (name, i) {
    const dir = new THREE.Vector3(i === 0 ? 1 : 0, i === 1 ? 1 : 0, i === 2 ? 1 : 0);
    axesScene.add(new THREE.ArrowHelper(dir, new THREE.Vector3(0, 0, 0), 1, axisColors[i], 0.3, 0.14));
    axisTips.push(dir.clone().multiplyScalar(1.22));
    const div = document.createElement("div");
    div.className = "axis-label";
    div.dataset.axis = name;
    div.textContent = name;
    div.style.color = "#" + axisColors[i].toString(16).padStart(6, "0");
    axisLabels.appendChild(div);
  });

  // State: explode in [0, 1]; position along the disassembly in [0, steps] (fractions animate).
  const state = { explode: 0, position: 0, target: 0, playing: false, selected: null };
  const stepCount = data.steps.length;
  const ease = function (t) { return 0.5 - 0.5 * Math.cos(Math.PI * t); };

  // The box of every shown piece where it is now (its offset added).
  function shownCorners() {
    const corners = [];
    pieces.forEach(function (p) {
      if (!p.group.visible) return;
      const lo = p.box.min, hi = p.box.max;
      for (let c = 0; c < 8; c++) {
        corners.push(new THREE.Vector3(c & 1 ? hi.x : lo.x, c & 2 ? hi.y : lo.y, c & 4 ? hi.z : lo.z)
          .add(p.group.position));
      }
    });
    return corners;
  }

  // Refit: keep the viewing direction, aim at the middle of what is shown and step back until every
  // corner of every shown piece's box is inside the view (with FIT_MARGIN), for the view's aspect.
  function fitCamera() {
    layout();
    const corners = shownCorners();
    if (!corners.length) return;
    const box = new THREE.Box3().setFromPoints(corners);
    const middle = box.getCenter(new THREE.Vector3());
    const back = camera.position.clone().sub(controls.target).normalize();
    camera.position.copy(middle).addScaledVector(back, 1);
    camera.lookAt(middle);
    camera.updateMatrixWorld();
    const right = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 0);
    const up = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 1);
    const tanV = Math.tan((camera.fov / 2) * Math.PI / 180), tanH = tanV * camera.aspect;
    let distance = 0;
    corners.forEach(function (c) {
      const rel = c.clone().sub(middle);
      const z = rel.dot(back);
      distance = Math.max(distance, z + FIT_MARGIN * Math.abs(rel.dot(up)) / tanV,
        z + FIT_MARGIN * Math.abs(rel.dot(right)) / tanH);
    });
    camera.position.copy(middle).addScaledVector(back, Math.max(distance, data.size / 50));
    controls.target.copy(middle);
    controls.update();
    dirty = true;
  }

  const ndc = new THREE.Vector3();
  function placeLabels() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    const show = numbersBox.checked;
    const meshes = pieces.filter(function (p) { return p.group.visible; }).map(function (p) { return p.mesh; });
    const ray = new THREE.Raycaster();
    pieces.forEach(function (p) {
      const div = p.label;
      const point = p.anchor.clone().add(p.group.position);
      ndc.copy(point).project(camera);
      const inView = ndc.z < 1 && Math.abs(ndc.x) <= 1 && Math.abs(ndc.y) <= 1;
      if (!show || !p.group.visible || !inView) { div.style.display = "none"; return; }
      const toPoint = point.clone().sub(camera.position);
      const distance = toPoint.length();
      ray.set(camera.position, toPoint.normalize());
      const hits = ray.intersectObjects(meshes, false);
      const behind = hits.length > 0 && hits[0].object !== p.mesh && hits[0].distance < distance;
      div.style.display = "block";
      div.classList.toggle("behind", behind);
      div.style.left = ((ndc.x + 1) / 2 * w) + "px";
      div.style.top = ((1 - ndc.y) / 2 * h) + "px";
    });
    // a faded number never covers one in front: it steps aside (hidden) where they would overlap
    pieces.forEach(function (p) { p.gaveWay = null; });
    const rects = pieces.filter(function (p) { return p.label.style.display === "block"; }).map(function (p) {
      return { p: p, r: p.label.getBoundingClientRect(), behind: p.label.classList.contains("behind") };
    });
    rects.forEach(function (a) {
      if (!a.behind) return;
      const clash = rects.some(function (b) {
        return b !== a && !b.behind && a.r.left < b.r.right && b.r.left < a.r.right && a.r.top < b.r.bottom &&
          b.r.top < a.r.bottom;
      });
      if (clash) { a.p.label.style.display = "none"; a.p.gaveWay = a.r; }
    });
  }

  function drawAxes() {
    const back = camera.position.clone().sub(controls.target).normalize();
    axesCamera.position.copy(back).multiplyScalar(4);
    axesCamera.up.copy(new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 1));
    axesCamera.lookAt(0, 0, 0);
    axesCamera.updateMatrixWorld();
    const size = renderer.getSize(new THREE.Vector2());
    renderer.setScissorTest(true);
    renderer.setViewport(0, 0, AXES_PX, AXES_PX);
    renderer.setScissor(0, 0, AXES_PX, AXES_PX);
    renderer.autoClear = false;
    renderer.clearDepth();
    renderer.render(axesScene, axesCamera);
    renderer.autoClear = true;
    renderer.setScissorTest(false);
    renderer.setViewport(0, 0, size.x, size.y);
    const h = canvas.clientHeight;
    axisTips.forEach(function (tip, i) {
      ndc.copy(tip).project(axesCamera);
      const div = axisLabels.children[i];
      div.style.left = ((ndc.x + 1) / 2 * AXES_PX) + "px";
      div.style.top = (h - AXES_PX + (1 - ndc.y) / 2 * AXES_PX) + "px";
    });
  }

  function layout() {
    pieces.forEach(function (p) {
      const offset = p.explode.clone().multiplyScalar(state.explode);
      let gone = false;
      if (p.rank !== null) {
        const f = Math.min(Math.max(state.position - p.rank, 0), 1);
        offset.addScaledVector(p.slide, ease(f));
        gone = f >= 1;
      }
      p.group.position.copy(offset);
      p.group.visible = p.enabled && !gone;
    });
  }

  const stepInfo = document.getElementById("stepinfo");
  function describeStep() {
    const n = Math.round(state.target);
    if (n === 0) return "assembled (" + stepCount + " steps)";
    const s = data.steps[n - 1];
    const last = n === stepCount ? " - piece " + data.pieces[data.pieces.length - 1].id + " stays" : "";
    return "step " + n + "/" + stepCount + ": piece " + s.piece + " slides " + s.direction + last;
  }

  function showInfo() {
    const box = document.getElementById("info");
    const p = state.selected === null ? null : byId[state.selected];
    pieces.forEach(function (q) { q.mesh.material.emissive.setHex(p && q === p ? 0x555555 : 0x000000); });
    if (!p) { box.textContent = "Click a piece to see it."; return; }
    const i = p.info;
    box.textContent = "Piece " + i.id + (i.id === data.key ? " (key)" : "") + ": " + i.voxels + " voxels, " +
      (i.direction ? "slides " + i.direction : "stays (last piece)") + (i.volume ? ", " + i.volume + " mm\u00b3" : "");
  }

  // Controls
  const slider = document.getElementById("explode");
  slider.addEventListener("input", function () {
    state.explode = Number(slider.value) / 1000;
    fitCamera(); // exploded pieces stay in the frame (and the assembly fills it again at 0)
  });
  document.getElementById("next").addEventListener("click", function () {
    state.playing = false; state.target = Math.min(Math.round(state.target) + 1, stepCount);
  });
  document.getElementById("back").addEventListener("click", function () {
    state.playing = false; state.target = Math.max(Math.round(state.target) - 1, 0);
  });
  const playButton = document.getElementById("play");
  playButton.addEventListener("click", function () {
    if (state.playing) { state.playing = false; state.target = Math.round(state.position); return; }
    if (state.position >= stepCount) { state.position = 0; }
    state.playing = true; state.target = stepCount;
  });
  document.getElementById("home").addEventListener("click", function () {
    homeCamera(); controls.target.copy(center); controls.update();
    if (state.explode > 0) fitCamera();
    dirty = true;
  });
  const list = document.getElementById("pieces");
  pieces.forEach(function (p) {
    const label = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox"; box.checked = true; box.dataset.piece = p.info.id;
    box.addEventListener("change", function () { p.enabled = box.checked; dirty = true; });
    const swatch = document.createElement("span");
    swatch.className = "swatch"; swatch.style.background = p.info.color;
    label.appendChild(box); label.appendChild(swatch);
    label.appendChild(document.createTextNode(String(p.info.id) + (p.info.id === data.key ? " key" : "")));
    list.appendChild(label);
  });

  // Picking: a click (not a drag) on a piece selects it.
  const raycaster = new THREE.Raycaster();
  function hitAt(clientX, clientY) {
    const rect = canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, -((clientY - rect.top) / rect.height) * 2 + 1);
    raycaster.setFromCamera(ndc, camera);
    const visible = pieces.filter(function (p) { return p.group.visible; }).map(function (p) { return p.mesh; });
    const hits = raycaster.intersectObjects(visible, false);
    return hits.length ? hits[0].object.userData.id : null;
  }
  let down = null;
  canvas.addEventListener("pointerdown", function (e) { down = [e.clientX, e.clientY]; });
  canvas.addEventListener("pointerup", function (e) {
    if (down && Math.abs(e.clientX - down[0]) + Math.abs(e.clientY - down[1]) < 5) {
      state.selected = hitAt(e.clientX, e.clientY);
      showInfo();
      dirty = true;
    }
    down = null;
  });

  function resize() {
    const w = canvas.clientWidth, h = canvas.clientHeight;
    if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) || canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
      renderer.setSize(w, h, false);
      camera.aspect = w / Math.max(h, 1);
      camera.updateProjectionMatrix();
      if (state.explode > 0) fitCamera();
      dirty = true;
    }
  }

  let last = null;
  function frame(now) {
    const dt = last === null ? 0 : Math.min((now - last) / 1000, 0.5);
    last = now;
    if (state.position !== state.target) {
      const speed = 1.1; // steps per second
      const delta = state.target - state.position;
      state.position += Math.sign(delta) * Math.min(Math.abs(delta), speed * dt);
      dirty = true;
    } else if (state.playing) {
      state.playing = false;
    }
    playButton.textContent = state.playing ? "\u275a\u275a pause" : "\u25b6 play";
    stepInfo.textContent = describeStep();
    resize();
    if (dirty) {
      dirty = false;
      layout();
      renderer.render(scene, camera);
      drawAxes();
      placeLabels();
    }
    requestAnimationFrame(frame);
  }
  showInfo();
  requestAnimationFrame(frame);

  window.interlock = {
    state: function () {
      return { explode: state.explode, position: state.position, target: state.target, selected: state.selected,
        visible: pieces.filter(function (p) { return p.group.visible; }).map(function (p) { return p.info.id; }) };
    },
    // The piece labels: id, text, centre and size in page pixels, shown, faded (another piece in front of
    // its point), gaveWay (faded and hidden where it would cover a number in front; its box is where it was).
    labels: function () {
      return pieces.map(function (p) {
        const r = p.gaveWay || p.label.getBoundingClientRect();
        return { id: p.info.id, text: p.label.textContent, x: r.left + r.width / 2, y: r.top + r.height / 2,
          width: r.width, height: r.height, shown: p.label.style.display === "block",
          behind: p.label.classList.contains("behind"), gaveWay: Boolean(p.gaveWay) };
      });
    },
    // The axis labels: name and centre in page pixels.
    axes: function () {
      return Array.prototype.map.call(axisLabels.children, function (d) {
        const r = d.getBoundingClientRect();
        return { axis: d.dataset.axis, x: r.left + r.width / 2, y: r.top + r.height / 2 };
      });
    },
    // Where the shown pieces' boxes fall in the view: the extreme normalized device coordinates (-1..1
    // is inside the frame) of their corners, and the camera's distance to its target.
    framing: function () {
      let lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
      shownCorners().forEach(function (c) {
        const v = c.clone().project(camera);
        lo = [Math.min(lo[0], v.x), Math.min(lo[1], v.y)];
        hi = [Math.max(hi[0], v.x), Math.max(hi[1], v.y)];
      });
      return { lo: lo, hi: hi, distance: camera.position.distanceTo(controls.target) };
    },
    // A point in page pixels where a click hits the piece, or null when it is hidden from the camera.
    pickablePoint: function (id) {
      const p = byId[id];
      if (!p || !p.group.visible) return null;
      const rect = canvas.getBoundingClientRect();
      const pos = p.mesh.geometry.getAttribute("position");
      const v = new THREE.Vector3();
      for (let t = 0; t < pos.count; t += 3) {
        v.set(0, 0, 0);
        for (let k = 0; k < 3; k++) v.add(new THREE.Vector3().fromBufferAttribute(pos, t + k));
        v.multiplyScalar(1 / 3).add(p.group.position).project(camera);
        if (Math.abs(v.x) > 0.98 || Math.abs(v.y) > 0.98) continue;
        const x = rect.left + (v.x + 1) / 2 * rect.width, y = rect.top + (1 - v.y) / 2 * rect.height;
        if (hitAt(x, y) === id) return [x, y];
      }
      return null;
    },
  };
})();
