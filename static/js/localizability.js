// Localizability: the predicted-error overlay of every ready region (a toggle and a legend on the map), and
// route assessment (click vertices on the map, POST /v1/regions/{id}/assess, the route drawn by its samples).

import { api, withToken } from "./api.js";
import { el, facts, fixed, notify } from "./ui.js";

const UNAVAILABLE = "#8b96a3";

/** The colour of a predicted error on the scale the server states (log-interpolated between its stops). */
export function colourOf(scale, error) {
  if (error === null || error === undefined) return UNAVAILABLE;
  const stops = scale.map((s) => [Math.log10(s.predicted_error_m), hexRgb(s.colour)]);
  const v = Math.log10(Math.max(error, 1e-9));
  if (v <= stops[0][0]) return scale[0].colour;
  for (let i = 1; i < stops.length; i++) {
    if (v <= stops[i][0]) {
      const t = (v - stops[i - 1][0]) / (stops[i][0] - stops[i - 1][0]);
      const rgb = stops[i - 1][1].map((c, k) => Math.round(c + t * (stops[i][1][k] - c)));
      return `rgb(${rgb.join(",")})`;
    }
  }
  return scale[scale.length - 1].colour;
}

function hexRgb(hex) {
  return [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
}

export class Localizability {
  constructor(map, regions) {
    this.map = map;
    this.regions = regions;
    this.layers = new Map(); // region id -> {version (generation and model), layer}
    this.scale = null;
    this.visible = false;
    this.control = this.makeControl();
    this.route = [];
    this.drawing = false;
    this.routeLayer = L.layerGroup().addTo(map);
    this.setupAssessment();
  }

  makeControl() {
    const Control = L.Control.extend({
      onAdd: () => {
        const box = el("div", { class: "leaflet-bar localizability-control" });
        const toggle = el("input", { type: "checkbox", id: "localizability-toggle" });
        toggle.addEventListener("change", () => this.show(toggle.checked));
        box.append(el("label", {}, toggle, " localizability"), el("div", { id: "localizability-legend", hidden: "" }));
        L.DomEvent.disableClickPropagation(box);
        return box;
      },
    });
    return new Control({ position: "topright" }).addTo(this.map);
  }

  /** Show or hide the overlay of every ready region. */
  async show(on) {
    this.visible = on;
    if (!on) {
      for (const { layer } of this.layers.values()) layer.remove();
      this.layers.clear();
      document.getElementById("localizability-legend").hidden = true;
      return;
    }
    await this.refresh();
  }

  /** (Re)load the overlay of each ready region (after a region changed, while shown). */
  async refresh() {
    if (!this.visible) return;
    const ready = [...this.regions.regions.values()].map((e) => e.region).filter((r) => r.state === "ready");
    for (const [id, { layer }] of [...this.layers]) {
      if (!ready.some((r) => r.id === id)) { layer.remove(); this.layers.delete(id); }
    }
    for (const region of ready) {
      const known = this.layers.get(region.id);
      try {
        const b = region.bounds;
        // one tiny box: the collection's properties (generation, reference altitude, HFOV, colour scale)
        const doc = await api(`/v1/regions/${region.id}/localizability?bbox=${b.west},${b.south},${b.west + 1e-6},${b.south + 1e-6}`);
        this.setScale(doc.properties);
        // a new generation, or a new measurement of it (POST .../localizability): its model names the job
        const version = `${doc.properties.generation}-${doc.properties.model}`;
        if (known && known.version === version) continue;
        if (known) known.layer.remove();
        const layer = L.tileLayer(withToken(`/v1/regions/${region.id}/localizability/{z}/{x}/{y}.png?v=${encodeURIComponent(version)}`), {
          bounds: L.latLngBounds([b.south, b.west], [b.north, b.east]), maxZoom: 22, maxNativeZoom: 18,
          opacity: 0.75, className: "localizability-tiles",
        }).addTo(this.map);
        layer.getContainer()?.setAttribute("data-region-id", region.id);
        this.layers.set(region.id, { version, layer });
      } catch (err) {
        if (err.status !== 409) notify(`localizability of ${region.name}: ${err.message}`);
      }
    }
  }

  setScale(props) {
    this.scale = props.colour_scale;
    const legend = document.getElementById("localizability-legend");
    const rows = props.colour_scale.map((s) => el("div", { class: "stop" },
      el("span", { class: "swatch", style: `background:${s.colour}` }), `${s.predicted_error_m} m`));
    legend.replaceChildren(el("div", { class: "meta" }, `predicted 95 % error at ${props.reference_altitude_m} m, HFOV ${props.hfov_deg}°`), ...rows);
    legend.hidden = false;
  }

  setupAssessment() {
    this.form = document.getElementById("assess-form");
    this.result = document.getElementById("assess-result");
    this.drawButton = document.getElementById("assess-draw");
    this.drawButton.addEventListener("click", () => this.startDrawing());
    this.map.on("click", (e) => {
      if (!this.drawing) return;
      this.route.push([e.latlng.lng, e.latlng.lat]);
      this.drawDraft();
    });
    this.form.addEventListener("submit", (event) => { event.preventDefault(); this.assess(); });
  }

  startDrawing() {
    this.drawing = true;
    this.route = [];
    this.routeLayer.clearLayers();
    this.result.replaceChildren(el("span", { class: "meta" }, "click the route's vertices on the map, then assess"));
    this.map.getContainer().classList.add("drawing");
  }

  drawDraft() {
    this.routeLayer.clearLayers();
    L.polyline(this.route.map(([lon, lat]) => [lat, lon]), { color: "#e5e7eb", weight: 2, dashArray: "4 4", className: "route-draft" })
      .addTo(this.routeLayer);
  }

  async assess() {
    const fields = new FormData(this.form);
    const regionId = fields.get("region_id");
    if (!regionId || this.route.length < 2) {
      this.result.replaceChildren(el("span", { class: "error" }, "pick a ready region and click at least two vertices"));
      return;
    }
    const body = { route: { type: "LineString", coordinates: this.route } };
    if (fields.get("altitude_m")) body.altitude_m = Number(fields.get("altitude_m"));
    this.drawing = false;
    this.map.getContainer().classList.remove("drawing");
    try {
      const doc = await api(`/v1/regions/${regionId}/assess`, { method: "POST", json: body });
      this.scale = doc.reference.colour_scale;
      this.drawAssessed(doc);
    } catch (err) {
      this.result.replaceChildren(el("span", { class: "error" }, err.message));
    }
  }

  drawAssessed(doc) {
    this.routeLayer.clearLayers();
    const samples = doc.samples;
    for (let i = 1; i < samples.length; i++) {
      const a = samples[i - 1], b = samples[i];
      const colour = b.available ? colourOf(this.scale, b.predicted_error_m) : UNAVAILABLE;
      L.polyline([[a.lat, a.lon], [b.lat, b.lon]], { color: colour, weight: 6, opacity: 0.95,
        dashArray: b.available ? null : "6 6", className: "assessed-route" }).addTo(this.routeLayer);
    }
    const s = doc.summary;
    this.result.replaceChildren(facts([
      ["samples", `${s.samples} every ${fixed(doc.spacing_m, 0)} m`],
      ["length", `${fixed(s.length_m, 0)} m`],
      ["available", `${fixed(100 * s.share_available, 0)} %`],
      ["mean error", s.mean_predicted_error_m === null ? null : `${fixed(s.mean_predicted_error_m, 0)} m`],
      ["p95 error", s.p95_predicted_error_m === null ? null : `${fixed(s.p95_predicted_error_m, 0)} m`],
      ["longest gap", `${fixed(s.longest_unavailable_m, 0)} m`],
    ]));
    this.result.dataset.samples = String(samples.length);
  }
}
