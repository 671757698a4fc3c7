// One-shot localization: drop an image, POST /v1/localize, show the fix, its uncertainty and the candidates.

import { api } from "./api.js";
import { el, facts, fixed } from "./ui.js";

const COLOUR = "#c084fc";

export class OneShot {
  constructor(map) {
    this.map = map;
    this.form = document.getElementById("oneshot-form");
    this.input = document.getElementById("oneshot-file");
    this.zone = document.getElementById("dropzone");
    this.result = document.getElementById("oneshot-result");
    this.layers = L.layerGroup().addTo(map);
    this.input.addEventListener("change", () => this.input.files.length && this.locate(this.input.files[0]));
    this.zone.addEventListener("dragover", (e) => { e.preventDefault(); this.zone.classList.add("over"); });
    this.zone.addEventListener("dragleave", () => this.zone.classList.remove("over"));
    this.zone.addEventListener("drop", (e) => {
      e.preventDefault();
      this.zone.classList.remove("over");
      if (e.dataTransfer.files.length) this.locate(e.dataTransfer.files[0]);
    });
  }

  async locate(file) {
    const fields = new FormData(this.form);
    const body = new FormData();
    if (!fields.get("region_id")) {
      this.show(el("span", { class: "error" }, "no ready region to search"));
      return;
    }
    body.append("image", file, file.name);
    for (const name of ["region_id", "altitude_m", "heading_deg", "hfov_deg"]) {
      const value = fields.get(name);
      if (value) body.append(name, value);
    }
    this.show(el("span", { class: "meta" }, `locating ${file.name}…`));
    try {
      const fix = await api("/v1/localize", { method: "POST", body });
      this.draw(fix, file.name);
    } catch (err) {
      this.show(el("span", { class: "error" }, err.message));
    } finally {
      this.input.value = "";
    }
  }

  show(...nodes) {
    this.result.replaceChildren(...nodes);
  }

  draw(fix, name) {
    this.layers.clearLayers();
    for (const c of fix.candidates || []) {
      L.circleMarker([c.lat, c.lon], { radius: 4, color: COLOUR, weight: 1, fillOpacity: 0.3, className: "candidate" })
        .bindTooltip(`candidate · score ${c.score.toFixed(3)}`).addTo(this.layers);
    }
    if (fix.lat !== null && fix.lon !== null) {
      const at = [fix.lat, fix.lon];
      if (fix.uncertainty_m) {
        L.circle(at, { radius: fix.uncertainty_m, color: COLOUR, weight: 1, fillOpacity: 0.15, className: "oneshot-uncertainty" })
          .addTo(this.layers);
      }
      L.circleMarker(at, { radius: 7, color: "#0b0f14", weight: 2, fillColor: COLOUR, fillOpacity: 1, className: "oneshot-fix" })
        .bindTooltip(`${name}: ${fix.status}`).addTo(this.layers);
      this.map.panTo(at);
    }
    const timing = fix.timing_ms && fix.timing_ms.total ? `${fixed(fix.timing_ms.total, 0)} ms` : null;
    this.show(el("div", { class: "oneshot", dataset: { status: fix.status } },
      el("strong", {}, `${name}: ${fix.status}`),
      facts([
        ["position", fix.lat !== null ? `${fixed(fix.lat, 6)}, ${fixed(fix.lon, 6)}` : "none"],
        ["confidence", fixed(fix.confidence, 2)],
        ["uncertainty", fix.uncertainty_m ? `${fixed(fix.uncertainty_m, 1)} m` : null],
        ["heading", fix.heading_deg !== null ? `${fixed(fix.heading_deg, 0)}°` : null],
        ["altitude", fix.altitude_m ? `${fixed(fix.altitude_m, 0)} m` : null],
        ["candidates", (fix.candidates || []).length],
        ["time", timing],
      ])));
  }
}
