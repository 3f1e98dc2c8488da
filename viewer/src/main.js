// The ovsg viewer: scene list with live progress, the point cloud (colour or by object), object boxes
// and labels, search (text, relational) with ranked results, and the scene graph's edges on demand.
// DOM contract for tests: the search input is #query, results are li[data-object-id] in rank order,
// and #results carries data-query with the text its items answer.

import {
  BufferAttribute,
  BufferGeometry,
  Color,
  Float32BufferAttribute,
  LineBasicMaterial,
  LineSegments,
  LinearSRGBColorSpace,
  PerspectiveCamera,
  Points,
  PointsMaterial,
  Scene,
  Vector3,
  WebGLRenderer,
} from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { ApiError, api, apiJson, onMissingKey, readEvents, setApiKey } from "./api.js";
import { parsePly } from "./ply.js";

const MAX_DISPLAY_POINTS = 400000; // the server decimates larger clouds for display
const TOP_K = 10;
const LABELS_SHOWN = 12; // with "labels" on: the largest objects' labels, plus every result's
const DIM = 0.28; // brightness of points outside the highlighted results while a search is shown
const HIGHLIGHT_SHARE = 0.85; // results scoring at least this share of the best one are highlighted
const MAX_HIGHLIGHTED = 5;
const RELATION_COLOURS = { on: 0xffb547, under: 0xb07a2a, inside: 0x4cc38a, next_to: 0x58a6ff, near: 0x6b7686 };

const $ = (selector) => document.querySelector(selector);
let frameQueued = false; // see requestRender
const state = {
  scene: null, // the open scene's record
  objects: [],
  byId: new Map(),
  graph: null,
  cloud: null, // {count, positions, colours, segments}
  results: [],
  watchers: new Map(), // scene id -> AbortController of its event stream
  hiddenRelations: new Set(["near"]), // toggled in the legend; "near" edges crowd a kitchen
};

// --- three.js -------------------------------------------------------------------------------------
const view = $("#view");
const renderer = new WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.outputColorSpace = LinearSRGBColorSpace; // vertex colours are shown as stored
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 2));
renderer.setClearColor(0x111418);
view.prepend(renderer.domElement);
const scene3d = new Scene();
const camera = new PerspectiveCamera(55, 1, 0.02, 200);
const controls = new OrbitControls(camera, renderer.domElement);
controls.enableDamping = true;
const layers = { points: null, boxes: null, hits: null, edges: null };

function resize() {
  const { clientWidth: w, clientHeight: h } = view;
  renderer.setSize(w, h, false);
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  requestRender();
}
new ResizeObserver(resize).observe(view);

function replaceLayer(name, object) {
  if (layers[name]) {
    scene3d.remove(layers[name]);
    layers[name].geometry.dispose();
  }
  layers[name] = object;
  if (object) scene3d.add(object);
  requestRender();
}

// The same colours as the rrd export: golden-ratio hues, HSV s = 0.65, v = 0.9.
function objectColour(id) {
  const h = (id * 0.618033988749895) % 1;
  const channel = (n) => {
    const k = (n + h * 6) % 6;
    return 0.9 - 0.9 * 0.65 * Math.max(0, Math.min(k, 4 - k, 1));
  };
  return [channel(5), channel(3), channel(1)];
}

function upVector() {
  const up = state.graph?.up ?? [0, 0, 1];
  return new Vector3(...up).normalize();
}

// Start looking the capture's way, else from above one side of the cloud's box.
function fitCamera() {
  const { positions, count } = state.cloud;
  const step = Math.max(1, Math.floor(count / 20000));
  const axes = [[], [], []];
  for (let i = 0; i < count; i += step) for (let a = 0; a < 3; a++) axes[a].push(positions[3 * i + a]);
  const pct = (values, q) => values.sort((x, y) => x - y)[Math.floor(q * (values.length - 1))];
  const lo = axes.map((v) => pct(v, 0.02));
  const hi = axes.map((v) => pct(v, 0.98));
  const centre = new Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
  const radius = new Vector3(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]).length() / 2;
  const up = upVector();
  camera.up.copy(up);
  const capture = state.graph?.camera;
  if (capture) {
    // Look the way the capture looked (levelled), at the middle of the cloud.
    const forward = new Vector3(...capture.forward);
    const level = forward.clone().addScaledVector(up, -forward.dot(up)).normalize();
    controls.target.copy(centre);
    camera.position.copy(centre).addScaledVector(level, -radius * 1.45).addScaledVector(up, radius * 0.8);
  } else {
    const side = new Vector3(1, 0, 0).cross(up);
    if (side.lengthSq() < 1e-3) side.set(0, 1, 0).cross(up);
    side.normalize();
    controls.target.copy(centre);
    camera.position.copy(centre).addScaledVector(side, radius * 1.5).addScaledVector(up, radius * 1.1);
  }
  controls.update();
  requestRender();
}

function buildPoints() {
  const { positions, count } = state.cloud;
  const geometry = new BufferGeometry();
  geometry.setAttribute("position", new BufferAttribute(positions, 3));
  geometry.setAttribute("color", new BufferAttribute(new Float32Array(count * 3), 3));
  const voxel = state.scene.params?.voxel_size ?? 0.02;
  const step = Math.max(1, state.scene.stats?.n_points / count || 1);
  const material = new PointsMaterial({ size: voxel * 1.7 * Math.sqrt(step), vertexColors: true });
  replaceLayer("points", new Points(geometry, material));
  paintPoints();
}

function paintPoints() {
  if (!layers.points) return;
  const { colours, segments, count } = state.cloud;
  const bySegment = document.querySelector("input[name=colour]:checked").value === "segment";
  const hits = new Set(highlighted().map((o) => o.id));
  const out = layers.points.geometry.attributes.color.array;
  const cache = new Map();
  for (let i = 0; i < count; i++) {
    const s = segments[i];
    let r = colours[3 * i], g = colours[3 * i + 1], b = colours[3 * i + 2];
    if (bySegment) {
      if (s < 0) r = g = b = 0.32;
      else {
        if (!cache.has(s)) cache.set(s, objectColour(s));
        [r, g, b] = cache.get(s);
      }
    }
    const k = hits.size && !hits.has(s) ? DIM : 1;
    out[3 * i] = r * k;
    out[3 * i + 1] = g * k;
    out[3 * i + 2] = b * k;
  }
  layers.points.geometry.attributes.color.needsUpdate = true;
  requestRender();
}

// 12 edges of each axis-aligned box, as one LineSegments geometry.
function boxLines(objects, colourOf) {
  const positions = [], colours = [];
  for (const o of objects) {
    const [x0, y0, z0] = o.aabb_min, [x1, y1, z1] = o.aabb_max;
    const c = [[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0], [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]];
    const rgb = colourOf(o);
    for (const [a, b] of [[0, 1], [1, 2], [2, 3], [3, 0], [4, 5], [5, 6], [6, 7], [7, 4], [0, 4], [1, 5], [2, 6], [3, 7]]) {
      positions.push(...c[a], ...c[b]);
      colours.push(...rgb, ...rgb);
    }
  }
  const geometry = new BufferGeometry();
  geometry.setAttribute("position", new Float32BufferAttribute(positions, 3));
  geometry.setAttribute("color", new Float32BufferAttribute(colours, 3));
  return new LineSegments(geometry, new LineBasicMaterial({ vertexColors: true }));
}

function drawBoxes() {
  const all = $("#show-boxes").checked && state.objects.length;
  replaceLayer("boxes", all ? boxLines(state.objects, (o) => objectColour(o.id).map((v) => v * 0.8)) : null);
  const accent = [1, 0.71, 0.28], other = [0.9, 0.92, 0.95];
  const hits = highlighted();
  replaceLayer("hits", hits.length ? boxLines(hits, (o) => (o.id === hits[0].id ? accent : other)) : null);
}

async function drawEdges() {
  const legend = $("#legend");
  if (!$("#show-edges").checked || !state.graph) {
    replaceLayer("edges", null);
    legend.textContent = $("#show-edges").checked ? "this scene has no graph" : "";
    return;
  }
  const positions = [], colours = [], counts = {};
  for (const e of state.graph.edges) {
    if (e.relation === "under") continue; // the inverse of "on": drawn once
    const a = state.byId.get(e.source), b = state.byId.get(e.target);
    if (!a || !b) continue;
    counts[e.relation] = (counts[e.relation] || 0) + 1;
    if (state.hiddenRelations.has(e.relation)) continue;
    const c = new Color(RELATION_COLOURS[e.relation]);
    positions.push(...a.centroid, ...b.centroid);
    colours.push(c.r, c.g, c.b, c.r, c.g, c.b);
  }
  const geometry = new BufferGeometry();
  geometry.setAttribute("position", new Float32BufferAttribute(positions, 3));
  geometry.setAttribute("color", new Float32BufferAttribute(colours, 3));
  const lines = new LineSegments(geometry, new LineBasicMaterial({ vertexColors: true, depthTest: false }));
  lines.renderOrder = 2;
  replaceLayer("edges", lines);
  legend.replaceChildren(
    ...Object.entries(counts).map(([relation, n]) => {
      const item = document.createElement("span");
      item.dataset.relation = relation;
      item.className = state.hiddenRelations.has(relation) ? "off" : "";
      item.title = "click to show or hide";
      const colour = `#${RELATION_COLOURS[relation].toString(16).padStart(6, "0")}`;
      item.innerHTML = `<i style="background:${colour}"></i>${relation.replace("_", " ")} ${n}`;
      item.addEventListener("click", () => {
        if (!state.hiddenRelations.delete(relation)) state.hiddenRelations.add(relation);
        drawEdges();
      });
      return item;
    }),
  );
}

// --- labels over the canvas -------------------------------------------------------------------------
const labelLayer = $("#labels");
// The results that stand out: the best, and those close to its score (not the long tail of top_k).
function highlighted() {
  const best = state.results[0]?.score ?? 0;
  if (best <= 0) return [];
  return state.results
    .filter((r, k) => k < MAX_HIGHLIGHTED && r.score >= HIGHLIGHT_SHARE * best)
    .map((r) => state.byId.get(r.id))
    .filter(Boolean);
}

function labelled() {
  const hits = highlighted();
  const hitIds = new Set(hits.map((o) => o.id));
  const rest = !$("#show-labels").checked ? [] : [...state.objects]
    .filter((o) => o.label && !hitIds.has(o.id))
    .sort((a, b) => b.n_points - a.n_points)
    .slice(0, LABELS_SHOWN);
  return [...hits.map((o) => [o, true]), ...rest.map((o) => [o, false])];
}

function drawLabels() {
  const items = labelled();
  while (labelLayer.children.length < items.length) labelLayer.appendChild(document.createElement("div"));
  while (labelLayer.children.length > items.length) labelLayer.lastChild.remove();
  const up = upVector();
  const w = view.clientWidth, h = view.clientHeight;
  items.forEach(([o, hit], k) => {
    const el = labelLayer.children[k];
    const half = new Vector3(...o.aabb_max).sub(new Vector3(...o.aabb_min)).dot(up) / 2;
    const p = new Vector3(...o.centroid).addScaledVector(up, Math.abs(half)).project(camera);
    const visible = p.z < 1 && Math.abs(p.x) < 1.05 && Math.abs(p.y) < 1.05;
    el.style.display = visible ? "" : "none";
    el.className = hit ? "hit" : "";
    el.textContent = hit ? `${k + 1}. ${o.label || "object " + o.id}` : o.label;
    el.style.left = `${((p.x + 1) / 2) * w}px`;
    el.style.top = `${((1 - p.y) / 2) * h}px`;
  });
}

// Frames are drawn on demand (a change, a drag, the damping after it), not continuously: software
// WebGL (headless Chromium, laptops on battery) spends most of its time redrawing a still picture.
function requestRender() {
  if (frameQueued) return;
  frameQueued = true;
  requestAnimationFrame(() => {
    frameQueued = false;
    if (controls.update()) requestRender(); // still moving (damping)
    renderer.render(scene3d, camera);
    if (state.objects.length) drawLabels();
  });
}
controls.addEventListener("change", requestRender);

// --- scenes ---------------------------------------------------------------------------------------
function setStatus(text) {
  $("#status").textContent = text;
}

function sceneItem(record) {
  let li = document.querySelector(`#scene-list li[data-scene-id="${record.id}"]`);
  if (!li) {
    li = document.createElement("li");
    li.dataset.sceneId = record.id;
    li.innerHTML = '<span class="name"></span><span class="badge"></span><span class="bar"><i></i></span>';
    li.addEventListener("click", () => openScene(record.id));
    $("#scene-list").prepend(li);
  }
  const progress = record.status === "ready" ? 1 : record.progress || 0;
  li.className = `${record.status}${state.scene?.id === record.id ? " open" : ""}`;
  li.querySelector(".name").textContent = record.name || record.id.slice(0, 8);
  li.querySelector(".name").title = record.id;
  li.querySelector(".badge").textContent =
    record.status === "running" ? `${record.stage} ${Math.round(progress * 100)}%` : record.status;
  li.querySelector(".bar").style.visibility = record.status === "running" || record.status === "queued" ? "" : "hidden";
  li.querySelector(".bar i").style.width = `${progress * 100}%`;
  return li;
}

function watch(record) {
  if (state.watchers.has(record.id) || record.status === "ready" || record.status === "failed") return;
  const abort = new AbortController();
  state.watchers.set(record.id, abort);
  readEvents(`/v1/scenes/${record.id}/events`, (name, data) => {
    if (name === "scene") {
      sceneItem(data);
      if (data.status === "ready" && new URLSearchParams(location.search).get("scene") === data.id) openScene(data.id);
    } else if (name === "deleted") {
      document.querySelector(`#scene-list li[data-scene-id="${data.id}"]`)?.remove();
    }
  }, abort.signal)
    .catch((e) => e.name !== "AbortError" && console.warn("event stream", record.id, e))
    .finally(() => state.watchers.delete(record.id));
}

async function loadScenes() {
  const records = await apiJson("/v1/scenes");
  for (const record of records) {
    sceneItem(record);
    watch(record);
  }
  return records;
}

async function openScene(id) {
  const record = await apiJson(`/v1/scenes/${id}`);
  sceneItem(record);
  history.replaceState(null, "", `/viewer?scene=${id}`);
  if (record.status !== "ready") {
    setStatus(`${record.name || id}: ${record.status}${record.error ? " — " + record.error : ""}`);
    watch(record);
    return;
  }
  document.body.dataset.state = "loading";
  state.scene = record;
  document.querySelectorAll("#scene-list li").forEach((li) => li.classList.toggle("open", li.dataset.sceneId === id));
  $("#scene-name").textContent = `in ${record.name || id.slice(0, 8)}`;
  setStatus("loading objects and points…");
  const [objects, ply, graph] = await Promise.all([
    apiJson(`/v1/scenes/${id}/objects`),
    api(`/v1/scenes/${id}/pointcloud.ply?max_points=${MAX_DISPLAY_POINTS}`).then((r) => r.arrayBuffer()),
    apiJson(`/v1/scenes/${id}/graph`).catch((e) => (e instanceof ApiError && e.status === 409 ? null : Promise.reject(e))),
  ]);
  state.objects = objects;
  state.byId = new Map(objects.map((o) => [o.id, o]));
  state.graph = graph;
  state.cloud = parsePly(ply);
  state.results = [];
  renderResults("", []);
  buildPoints();
  fitCamera();
  drawBoxes();
  await drawEdges();
  for (const input of [$("#query"), $("#relation-text")]) input.disabled = false;
  const edges = graph ? `, ${graph.edges.length} relations` : "";
  setStatus(`${record.name || id}: ${objects.length} objects, ${record.stats?.n_points ?? state.cloud.count} points` +
    (state.cloud.count < (record.stats?.n_points ?? 0) ? ` (${state.cloud.count} shown)` : "") + edges);
  document.body.dataset.state = "ready";
  if ($("#query").value.trim()) search();
}

// --- search ---------------------------------------------------------------------------------------
let searchSeq = 0;
async function search() {
  if (!state.scene) return;
  const text = $("#query").value.trim();
  const seq = ++searchSeq;
  if (!text) {
    state.results = [];
    renderResults("", []);
    paintPoints();
    drawBoxes();
    return;
  }
  const body = { text, top_k: TOP_K };
  const type = $("#relation-type").value, anchor = $("#relation-text").value.trim();
  if (type && anchor) body.relation = { type, text: anchor };
  let results;
  try {
    ({ results } = await apiJson(`/v1/scenes/${state.scene.id}/query`, {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify(body),
    }));
  } catch (e) {
    if (seq === searchSeq) setStatus(`search failed: ${e.message}`);
    return;
  }
  if (seq !== searchSeq) return; // a newer search is on its way
  state.results = results;
  renderResults(text, results);
  paintPoints();
  drawBoxes();
}

function element(tag, className, text) {
  const el = document.createElement(tag);
  if (className) el.className = className;
  if (text !== undefined) el.textContent = text;
  return el;
}

function renderResults(text, results) {
  const list = $("#results");
  list.dataset.query = text;
  list.replaceChildren();
  if (text && !results.length) {
    const li = document.createElement("li");
    li.className = "empty";
    li.textContent = "no objects match";
    list.append(li);
  }
  results.forEach((hit, k) => {
    const li = document.createElement("li");
    li.dataset.objectId = hit.id;
    li.dataset.score = hit.score;
    // Labels are user text (prompt lists): built with textContent, never as HTML.
    const [r, g, b] = objectColour(hit.id).map((v) => Math.round(v * 255));
    const swatch = element("span", "swatch");
    swatch.style.background = `rgb(${r},${g},${b})`;
    const detail = hit.anchor
      ? `${hit.relation.replace("_", " ")} ${hit.anchor.label || "object " + hit.anchor.id}`
      : `${hit.n_points} points`;
    const label = element("span", "label", hit.label || `object ${hit.id}`);
    label.prepend(swatch);
    label.append(element("small", "", detail));
    li.append(element("span", "rank", String(k + 1)), element("span", "nothumb"), label,
      element("span", "score", hit.score.toFixed(3)));
    li.addEventListener("click", () => focusObject(hit.id));
    list.append(li);
    if (hit.best_view) thumbnail(hit.id).then((url) => {
      const img = document.createElement("img");
      img.src = url;
      img.alt = hit.label;
      li.querySelector(".nothumb")?.replaceWith(img);
    }).catch(() => {});
  });
}

async function thumbnail(objectId) {
  const response = await api(`/v1/scenes/${state.scene.id}/objects/${objectId}/thumbnail.jpg`);
  return URL.createObjectURL(await response.blob());
}

function focusObject(id) {
  const o = state.byId.get(id);
  if (!o) return;
  const target = new Vector3(...o.centroid);
  const size = new Vector3(...o.aabb_max).sub(new Vector3(...o.aabb_min)).length();
  const offset = camera.position.clone().sub(controls.target).normalize().multiplyScalar(Math.max(size * 2.5, 1.2));
  controls.target.copy(target);
  camera.position.copy(target).add(offset);
  requestRender();
}

// --- wiring ---------------------------------------------------------------------------------------
function debounce(fn, ms) {
  let timer;
  return () => {
    clearTimeout(timer);
    timer = setTimeout(fn, ms);
  };
}

function askKey() {
  const dialog = $("#key-dialog");
  $("#key-input").value = "";
  dialog.showModal();
  return new Promise((resolve) => {
    dialog.addEventListener("close", () => {
      const key = $("#key-input").value.trim();
      if (dialog.returnValue === "save" && key) setApiKey(key);
      resolve(dialog.returnValue === "save" && Boolean(key));
    }, { once: true });
  });
}

onMissingKey(askKey);
$("#key-button").addEventListener("click", async () => (await askKey()) && location.reload());
const searchSoon = debounce(search, 250);
$("#query").addEventListener("input", searchSoon);
$("#query").addEventListener("keydown", (e) => e.key === "Enter" && search());
$("#relation-type").addEventListener("change", search);
$("#relation-text").addEventListener("input", searchSoon);
document.querySelectorAll("input[name=colour]").forEach((el) => el.addEventListener("change", paintPoints));
$("#show-boxes").addEventListener("change", drawBoxes);
$("#show-edges").addEventListener("change", drawEdges);

resize();
loadScenes()
  .then((records) => {
    const wanted = new URLSearchParams(location.search).get("scene");
    const ready = records.filter((r) => r.status === "ready");
    const id = wanted || ready[ready.length - 1]?.id;
    if (id) return openScene(id);
    document.body.dataset.state = "ready";
  })
  .catch((e) => {
    setStatus(`cannot reach the API: ${e.message}`);
    document.body.dataset.state = "error";
  });
