// e3grasp demo page: choose or upload an RGB-D frame, POST it to /v1/demo/detect, show the overlay,
// a sortable grasp table and the timing breakdown. Plain browser JS, no build step, no dependencies.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { samples: [], rows: [], sortKey: "rank", ascending: true };

// Same ramp as e3grasp_client.overlay.SCORE_MAP, so table swatches match the drawn grippers.
const SCORE_MAP = [[0.0, 220, 40, 40], [0.5, 250, 220, 40], [1.0, 40, 200, 70]];

function scoreColor(score) {
  const x = Math.min(Math.max(score, 0), 1);
  for (let i = 1; i < SCORE_MAP.length; i++) {
    const [x0, ...c0] = SCORE_MAP[i - 1];
    const [x1, ...c1] = SCORE_MAP[i];
    if (x <= x1) {
      const f = (x - x0) / (x1 - x0);
      return `rgb(${c0.map((c, k) => Math.round(c + f * (c1[k] - c))).join(",")})`;
    }
  }
  return "rgb(40,200,70)";
}

function showError(message) {
  $("error").textContent = message;
  $("error").hidden = false;
  $("status").textContent = "";
}

function clearError() {
  $("error").hidden = true;
  $("error").textContent = "";
}

function numberField(id, name) {
  const value = Number.parseFloat($(id).value);
  if (!Number.isFinite(value)) throw new Error(`${name}: must be a number`);
  return value;
}

function setIntrinsics(k, depthScale) {
  for (const key of ["fx", "fy", "cx", "cy"]) {
    if (k[key] !== undefined) $(key).value = k[key];
  }
  if (depthScale !== undefined) $("depth-scale").value = depthScale;
}

function sourceMode() {
  return $("source-upload").checked ? "upload" : "sample";
}

function updateSourceBoxes() {
  const upload = sourceMode() === "upload";
  $("upload-box").hidden = !upload;
  $("sample-box").hidden = upload;
  if (!upload) selectSample();
}

function selectSample() {
  const sample = state.samples.find((s) => s.name === $("sample").value);
  if (sample) setIntrinsics(sample.intrinsics, sample.depth_scale);
}

async function errorText(response) {
  let body = null;
  try {
    body = await response.json();
  } catch (_) {
    // not JSON: fall through to the status line
  }
  if (body && body.error) {
    const { field, message } = body.error;
    return field && !message.startsWith(`${field}:`) ? `${field}: ${message}` : message;
  }
  if (body && body.detail) return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
  return `HTTP ${response.status} ${response.statusText}`;
}

async function fetchBlob(url, what) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${what}: ${await errorText(response)}`);
  return response.blob();
}

async function frameParts() {
  if (sourceMode() === "sample") {
    const sample = state.samples.find((s) => s.name === $("sample").value);
    if (!sample) throw new Error("sample: choose a sample frame or switch to upload");
    return [await fetchBlob(sample.rgb_url, "rgb"), await fetchBlob(sample.depth_url, "depth")];
  }
  const rgb = $("rgb-file").files[0];
  const depth = $("depth-file").files[0];
  if (!rgb) throw new Error("rgb: choose an RGB image (PNG or JPEG)");
  if (!depth) throw new Error("depth: choose a 16-bit depth PNG");
  return [rgb, depth];
}

function buildMeta() {
  return {
    intrinsics: { fx: numberField("fx", "fx"), fy: numberField("fy", "fy"), cx: numberField("cx", "cx"), cy: numberField("cy", "cy") },
    depth_scale: numberField("depth-scale", "depth scale"),
    frame_id: "camera",
    options: {
      max_grasps: Math.round(numberField("top-k", "top-k")),
      min_score: numberField("min-score", "min score"),
      min_width: numberField("min-width", "min width"),
      max_width: numberField("max-width", "max width"),
      collision_check: $("collision").checked,
    },
  };
}

async function detect(event) {
  event.preventDefault();
  clearError();
  $("detect").disabled = true;
  $("status").textContent = "Detecting…";
  const started = performance.now();
  try {
    const meta = buildMeta();
    const [rgb, depth] = await frameParts();
    const form = new FormData();
    form.append("rgb", rgb, "rgb");
    form.append("depth", depth, "depth");
    form.append("meta", JSON.stringify(meta));
    const query = `draw=${meta.options.max_grasps}&heatmap=${$("heatmap").checked}`;
    const response = await fetch(`/v1/demo/detect?${query}`, { method: "POST", body: form });
    if (!response.ok) throw new Error(await errorText(response));
    render(await response.json(), performance.now() - started);
  } catch (err) {
    showError(err.message || String(err));
  } finally {
    $("detect").disabled = false;
  }
}

function tiltDegrees(rotation) {
  // Angle between the approach axis (first column) and the camera's viewing direction (+z).
  const az = rotation[2][0];
  return (Math.acos(Math.min(Math.max(az, -1), 1)) * 180) / Math.PI;
}

function render(body, roundTripMs) {
  const img = $("overlay");
  img.src = `data:image/png;base64,${body.overlay_png}`;
  img.hidden = false;
  img.dataset.requestId = body.request_id;
  state.rows = body.grasps.map((g, i) => ({
    rank: i + 1,
    score: g.score,
    width: g.width,
    depth: g.depth,
    x: g.position[0],
    y: g.position[1],
    z: g.position[2],
    tilt: tiltDegrees(g.rotation_matrix),
  }));
  renderTable();
  const timings = $("timings").tBodies[0];
  timings.replaceChildren();
  const entries = Object.entries(body.timings_ms).concat([["browser round trip", roundTripMs]]);
  for (const [name, ms] of entries) {
    const tr = timings.insertRow();
    tr.insertCell().textContent = name;
    tr.insertCell().textContent = Number(ms).toFixed(1);
  }
  const warnings = $("warnings");
  warnings.replaceChildren(...body.warnings.map((w) => Object.assign(document.createElement("li"), { textContent: w })));
  $("status").textContent = `${body.grasps.length} grasps · ${body.model_id} · request ${body.request_id}`;
}

function renderTable() {
  const { rows, sortKey, ascending } = state;
  rows.sort((a, b) => (ascending ? 1 : -1) * (a[sortKey] - b[sortKey]));
  const tbody = $("grasps").tBodies[0];
  tbody.replaceChildren();
  for (const row of rows) {
    const tr = tbody.insertRow();
    tr.insertCell().textContent = row.rank;
    const score = tr.insertCell();
    score.textContent = row.score.toFixed(3);
    score.style.borderLeft = `6px solid ${scoreColor(row.score)}`;
    for (const key of ["width", "depth", "x", "y", "z"]) tr.insertCell().textContent = row[key].toFixed(3);
    tr.insertCell().textContent = row.tilt.toFixed(0);
  }
  for (const th of $("grasps").tHead.rows[0].cells) {
    th.classList.toggle("sorted-asc", th.dataset.key === sortKey && ascending);
    th.classList.toggle("sorted-desc", th.dataset.key === sortKey && !ascending);
  }
}

function sortBy(event) {
  const key = event.target.dataset.key;
  if (!key) return;
  state.ascending = state.sortKey === key ? !state.ascending : key === "rank";
  state.sortKey = key;
  renderTable();
}

async function readIntrinsicsFile() {
  const file = $("intrinsics-file").files[0];
  if (!file) return;
  try {
    const k = JSON.parse(await file.text());
    if (k.fx === undefined && Array.isArray(k.K)) Object.assign(k, { fx: k.K[0][0], fy: k.K[1][1], cx: k.K[0][2], cy: k.K[1][2] });
    if (![k.fx, k.fy, k.cx, k.cy].every(Number.isFinite)) throw new Error("needs numbers fx, fy, cx, cy (or K)");
    setIntrinsics(k, k.depth_scale);
    clearError();
  } catch (err) {
    showError(`intrinsics: ${file.name}: ${err.message}`);
  }
}

async function loadSamples() {
  const response = await fetch("/v1/demo/samples");
  if (!response.ok) throw new Error(`samples: ${await errorText(response)}`);
  state.samples = (await response.json()).samples;
  const select = $("sample");
  select.replaceChildren(
    ...state.samples.map((s) => Object.assign(document.createElement("option"), { value: s.name, textContent: `${s.name} (${s.width ?? "?"}×${s.height ?? "?"})` })),
  );
  if (state.samples.length === 0) {
    $("no-samples").hidden = false;
    $("source-upload").checked = true;
  }
  updateSourceBoxes();
}

async function loadModel() {
  const response = await fetch("/v1/model");
  if (response.ok) $("model").textContent = `model: ${(await response.json()).model_id}`;
}

function init() {
  $("controls").addEventListener("submit", detect);
  $("source-sample").addEventListener("change", updateSourceBoxes);
  $("source-upload").addEventListener("change", updateSourceBoxes);
  $("sample").addEventListener("change", selectSample);
  $("intrinsics-file").addEventListener("change", readIntrinsicsFile);
  $("grasps").tHead.addEventListener("click", sortBy);
  Promise.all([loadSamples(), loadModel()])
    .then(() => document.body.setAttribute("data-ready", "true"))
    .catch((err) => showError(err.message || String(err)));
}

init();
