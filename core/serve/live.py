"""The live mission page of ``novelmap serve``: ``GET /`` in a browser (docs/serve.md).

One HTML page (:data:`PAGE`, its script and style inline: nothing comes from
anywhere but the service) shows a session as it flies: the survey image with
the grid, the cells collected (shaded; labelled ones in another shade), the
path so far and the next waypoint, the novelty heatmap of the latest image,
the segmenter's prediction of it in the world's class colours, and the
mission, energy and retrain state. It follows the session through
server-sent events (``GET /live/events``): :func:`state` is sent whenever it
changes, polled a few times a second, never more than the page needs.

Routes (``novelmap.serve.app``): ``/`` (HTML when the client asks for HTML,
the service's JSON otherwise) and ``/live`` (always HTML), ``/live/survey.png``,
``/live/events?session=ID`` (without it: the session changed last) and
``/live/sessions/{id}/prediction.png``.
"""

from __future__ import annotations

import asyncio
import functools
import json
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import numpy as np

from novelmap.geo.palette import class_palette, colour_lookup
from novelmap.serve.sessions import PENDING, Service, Session

#: How often an event stream looks for a change, and how long one stream lasts before
#: the browser reconnects (EventSource does, after ``retry`` ms): a stream never
#: outlives a stopping service by more than this.
POLL_S = 0.1
STREAM_S = 30.0
#: The survey picture is block-averaged to at most this many pixels a side.
SURVEY_PX = 1024


def png(rgb: np.ndarray) -> bytes:
    """An ``(H, W, 3)`` RGB array (0-255) as PNG bytes."""
    import cv2

    bgr = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8)[..., ::-1])
    ok, encoded = cv2.imencode(".png", bgr)
    if not ok:
        raise RuntimeError("cv2 could not encode a PNG")
    return encoded.tobytes()


def survey_png(service: Service) -> bytes:
    """The part of the survey the grid covers, RGB (first three bands; one band grey)."""
    grid, image = service.grid, service.world.survey.image
    h, w = grid.rows * grid.cell_size, grid.cols * grid.cell_size
    bands = np.asarray(image[:h, :w])
    bands = bands[..., :3] if bands.shape[-1] >= 3 else np.repeat(bands[..., :1], 3, axis=-1)
    k = max(1, -(-max(h, w) // SURVEY_PX))
    if k > 1:
        hh, ww = (bands.shape[0] // k) * k, (bands.shape[1] // k) * k
        bands = bands[:hh, :ww].reshape(hh // k, k, ww // k, k, 3).mean(axis=(1, 3))
    return png(np.clip(np.asarray(bands, np.float64) * 255.0 + 0.5, 0, 255))


def palette(service: Service) -> list[list[int]]:
    world = service.world
    return [list(c) for c in class_palette(world.class_names, world.class_colours)]


def _latest(session: Session) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The session's latest mission and the answer of its latest step, if any."""
    missions = session.data["missions"]
    if not missions:
        return None, None
    m = missions[-1]
    answered = m.get("answered")
    return m, (answered or {}).get("answer")


@functools.lru_cache(maxsize=64)
def _heatmap(store: Any, sid: str, mission: int, step: int) -> list:
    """A step's stored heatmap as the page draws it. A step's file is written once
    and never changes, so each stream's polls (ten a second, under the session's
    lock) read it from disk once."""
    array = store.read_array(sid, Session._heat_name(mission, step))
    return np.round(np.asarray(array, np.float64), 4).tolist()


def state(session: Session) -> dict[str, Any]:
    """What the page draws of ``session`` now (JSON)."""
    with session.lock:
        data = session.data
        m, answer = _latest(session)
        heat = None
        if m is not None and m["steps"] and m["scored"]:
            heat = _heatmap(session.store, session.sid, m["mission"], m["steps"] - 1)
        retrain = dict(data["retrain"])
        model = data["model"]
        flying = m is not None and m["state"] == "flying"
        return {
            "session": session.sid,
            "missions": len(data["missions"]),
            "mission": None
            if m is None
            else {
                "mission": m["mission"],
                "planner": m["planner"],
                "state": m["state"],
                "home": m["home"],
                "energy": m["energy"],
                "steps": m["steps"],
                "path": m["path"],
                "next": m["path"][-1] if flying else None,
                "energy_left": m["energy"] - (len(m["path"]) - 1),
                "error": m["error"],
                "thresholds": m.get("thresholds"),
            },
            "latest": answer,
            "heatmap": heat,
            "collected": data["collected"],
            "labelled": data["labelled"],
            "retrain": {
                k: retrain.get(k)
                for k in ("state", "error", "mission", "pool", "epoch", "loss", "alpha", "beta")
            },
            "retrains": data["retrains"],
            "model": None if model is None else {"alpha": model["alpha"], "beta": model["beta"]},
            # The prediction image changes with the latest image and with the model.
            "prediction": None
            if answer is None or model is None
            else f"{m['mission']}-{m['steps']}-{data['retrains']}",
        }


def prediction_png(service: Service, session: Session) -> bytes | None:
    """The current model's prediction of the latest image, in class colours; ``None``
    without a model or an image, or while a retrain has the model."""
    with session.lock:
        m, answer = _latest(session)
        if answer is None or session.data["model"] is None:
            return None
        if session.data["retrain"]["state"] in PENDING:
            return None
        image = session.store.read_array(
            session.sid, f"images/{answer['cell'][0]}_{answer['cell'][1]}.npy"
        )
        parts = session._runtime()
        proba = parts.segmenter.predict_proba(image[None].astype(np.float32))[0]
    lut = colour_lookup(palette(service))
    return png(lut[np.argmax(proba, axis=-1).astype(np.int64)])


def followed(service: Service, sid: str | None) -> Session | None:
    """The session ``sid``, or without it the one that committed last."""
    if sid:
        return service.sessions.get(sid)
    if not service.sessions:
        return None
    return max(service.sessions.values(), key=lambda s: service.store.changed(s.sid))


async def events(
    service: Service,
    sid: str | None,
    stopping: Callable[[], bool],
    disconnected: Callable[[], Any],
    run: Callable[..., Any],
) -> AsyncIterator[bytes]:
    """Server-sent events: ``state`` whenever it changes (and once at the start)."""
    yield b"retry: 300\n\n"
    sent, started = None, time.monotonic()
    info = {"grid": [service.grid.rows, service.grid.cols], "palette": palette(service)}
    info["class_names"] = list(service.world.class_names)
    yield f"event: service\ndata: {json.dumps(info)}\n\n".encode()
    while not stopping() and time.monotonic() - started < STREAM_S:
        session = followed(service, sid)
        text = "null" if session is None else json.dumps(await run(state, session))
        if text != sent:
            sent = text
            yield f"event: state\ndata: {text}\n\n".encode()
        if await disconnected():
            return
        await asyncio.sleep(POLL_S)


PAGE = """<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>novelmap: live mission</title>
<style>
  body { font: 14px system-ui, sans-serif; margin: 12px; color: #222; background: #fafafa; }
  h1 { font-size: 18px; margin: 0 0 8px; }
  #panels { display: flex; gap: 16px; flex-wrap: wrap; align-items: flex-start; }
  figure { margin: 0; }
  #map-figure { max-width: 560px; }
  #map { max-width: 560px; height: auto; }
  #views { display: flex; gap: 12px; margin-top: 10px; }
  #views figure { width: 192px; }
  figcaption { font-size: 12px; color: #555; margin-top: 4px; }
  canvas, img { image-rendering: pixelated; border: 1px solid #ccc; background: #fff; }
  #status td { padding: 1px 8px 1px 0; }
  #legend span { display: inline-block; margin-right: 10px; }
  #legend i { display: inline-block; width: 12px; height: 12px; margin-right: 4px;
              vertical-align: -2px; border: 1px solid #999; }
</style>
</head>
<body>
<h1>novelmap: live mission <span id="session"></span></h1>
<div id="panels">
  <figure id="map-figure">
    <canvas id="map" width="512" height="512" data-path-length="0"></canvas>
    <figcaption>Survey and grid: collected cells shaded (labelled: green, waiting for
      labels: yellow), the path so far (red) and the next waypoint (ring).</figcaption>
  </figure>
  <div>
    <table id="status">
      <tr><td>mission</td><td id="mission">none yet</td></tr>
      <tr><td>state</td><td id="mission-state">-</td></tr>
      <tr><td>planner</td><td id="planner">-</td></tr>
      <tr><td>steps</td><td id="steps">0</td></tr>
      <tr><td>energy left</td><td id="energy">-</td></tr>
      <tr><td>next waypoint</td><td id="next">-</td></tr>
      <tr><td>collected / labelled</td><td id="cells">0 / 0</td></tr>
      <tr><td>retrain</td><td id="retrain">idle</td></tr>
      <tr><td>model</td><td id="model">none yet</td></tr>
    </table>
    <div id="views">
      <figure>
        <canvas id="heat" width="192" height="192"></canvas>
        <figcaption id="heat-caption">Novelty of the latest image: none yet</figcaption>
      </figure>
      <figure>
        <img id="prediction" width="192" height="192" alt="no prediction yet">
        <figcaption>Prediction of the latest image, in class colours</figcaption>
      </figure>
    </div>
    <div id="legend"></div>
  </div>
</div>
<script>
"use strict";
const params = new URLSearchParams(location.search);
const map = document.getElementById("map"), ctx = map.getContext("2d");
const survey = new Image();
let service = null, current = null;
survey.onload = () => { map.width = survey.width; map.height = survey.height; draw(); };
survey.src = "/live/survey.png";
const text = (id, value) => { document.getElementById(id).textContent = value; };

function cellBox(cell) {
  const [rows, cols] = service.grid, w = map.width / cols, h = map.height / rows;
  return [cell[1] * w, cell[0] * h, w, h];
}
function centre(cell) { const [x, y, w, h] = cellBox(cell); return [x + w / 2, y + h / 2]; }

function draw() {
  if (!service || !survey.complete) return;
  ctx.drawImage(survey, 0, 0, map.width, map.height);
  const [rows, cols] = service.grid;
  ctx.strokeStyle = "rgba(255,255,255,0.35)"; ctx.lineWidth = 1;
  for (let r = 0; r <= rows; r++) { const y = r * map.height / rows;
    ctx.beginPath(); ctx.moveTo(0, y); ctx.lineTo(map.width, y); ctx.stroke(); }
  for (let c = 0; c <= cols; c++) { const x = c * map.width / cols;
    ctx.beginPath(); ctx.moveTo(x, 0); ctx.lineTo(x, map.height); ctx.stroke(); }
  let drawn = 0;
  if (current) {
    const labelled = new Set(current.labelled.map(String));
    for (const cell of current.collected) {
      ctx.fillStyle = labelled.has(String(cell)) ? "rgba(40,200,80,0.45)" : "rgba(255,210,0,0.45)";
      ctx.fillRect(...cellBox(cell));
    }
    const m = current.mission;
    if (m) {
      ctx.strokeStyle = "#e0202a"; ctx.lineWidth = 3; ctx.beginPath();
      m.path.forEach((cell, i) => { const [x, y] = centre(cell);
        i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
      ctx.stroke();
      drawn = m.path.length;
      const [hx, hy] = centre(m.home);
      ctx.fillStyle = "#e0202a"; ctx.fillRect(hx - 5, hy - 5, 10, 10);
      if (m.next) { const [x, y, w, h] = cellBox(m.next);
        ctx.strokeStyle = "#fff"; ctx.lineWidth = 3; ctx.beginPath();
        ctx.arc(x + w / 2, y + h / 2, Math.min(w, h) / 3, 0, 2 * Math.PI); ctx.stroke(); }
    }
  }
  map.dataset.pathLength = String(drawn);
}

function ramp(t) {  // dark blue -> teal -> yellow: a viridis-like ramp
  t = Math.max(0, Math.min(1, t));
  const stops = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  const x = t * (stops.length - 1), i = Math.min(stops.length - 2, Math.floor(x)), f = x - i;
  return stops[i].map((v, k) => Math.round(v + f * (stops[i + 1][k] - v)));
}
function drawHeat(heat, m) {
  const canvas = document.getElementById("heat"), g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!heat) { text("heat-caption", "Novelty of the latest image: none (no model yet)"); return; }
  const flat = heat.flat().filter(Number.isFinite);
  const lo = Math.min(...flat), hi = Math.max(...flat), span = hi - lo || 1;
  const h = heat.length, w = heat[0].length;
  heat.forEach((row, r) => row.forEach((v, c) => {
    g.fillStyle = `rgb(${ramp((v - lo) / span).join(",")})`;
    g.fillRect(c * canvas.width / w, r * canvas.height / h, canvas.width / w + 1, canvas.height / h + 1);
  }));
  text("heat-caption", `Novelty of the latest image (step ${m.steps}): ${lo.toFixed(3)} to ${hi.toFixed(3)}`);
}

function show(s) {
  current = s;
  if (!s) { draw(); return; }
  text("session", s.session);
  const m = s.mission;
  text("mission", m ? `${m.mission} of ${s.missions}` : "none yet");
  text("mission-state", m ? m.state + (m.error ? ` (${m.error})` : "") : "-");
  text("planner", m ? m.planner : "-");
  text("steps", m ? m.steps : 0);
  text("energy", m ? `${m.energy_left} of ${m.energy}` : "-");
  text("next", m && m.next ? `[${m.next.join(", ")}]` : "-");
  text("cells", `${s.collected.length} / ${s.labelled.length}`);
  const r = s.retrain;
  text("retrain", r.state + (r.epoch != null && r.state === "training" ? `, epoch ${r.epoch}` : "")
                   + (r.error ? ` (${r.error})` : ""));
  text("model", s.model ? `${s.retrains} retrains; alpha ${s.model.alpha.toFixed(3)}, beta ${s.model.beta.toFixed(3)}` : "none yet");
  drawHeat(s.heatmap, m);
  const img = document.getElementById("prediction");
  if (s.prediction && img.dataset.version !== s.prediction) {
    img.dataset.version = s.prediction;
    img.src = `/live/sessions/${s.session}/prediction.png?v=${s.prediction}`;
  }
  draw();
}

const query = params.get("session") ? `?session=${encodeURIComponent(params.get("session"))}` : "";
const source = new EventSource("/live/events" + query);
source.addEventListener("service", (e) => {
  service = JSON.parse(e.data);
  const legend = document.getElementById("legend");
  legend.replaceChildren(...service.class_names.map((name, i) => {
    const item = document.createElement("span"), swatch = document.createElement("i");
    swatch.style.background = `rgb(${service.palette[i].join(",")})`;
    item.append(swatch, name);
    return item;
  }));
  draw();
});
source.addEventListener("state", (e) => show(JSON.parse(e.data)));
</script>
</body>
</html>
"""
