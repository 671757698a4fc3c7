// Regions: footprints and imagery (tile layers) on the map, the list in the side panel, upload and delete.

import { api, withToken } from "./api.js";
import { badge, el, notify } from "./ui.js";

const STATE_COLOURS = { ready: "#4ea1ff", pending: "#f2b21c", ingesting: "#f2b21c", failed: "#ef4444" };

function latLngBounds(b) {
  return L.latLngBounds([b.south, b.west], [b.north, b.east]);
}

export class Regions {
  /** onDeleted(id) after the page deleted a region; onJob(job) after it queued one. */
  constructor(map, { onDeleted, onJob } = {}) {
    this.map = map;
    this.onDeleted = onDeleted;
    this.onJob = onJob;
    this.regions = new Map(); // id -> {region, footprint, tiles, generation}
    this.list = document.getElementById("regions");
    this.select = document.getElementById("oneshot-region");
    this.selects = [this.select, document.getElementById("assess-region")].filter(Boolean);
    this.fitted = false;
  }

  /** (Re)load every region from the API. */
  async load() {
    const regions = await api("/v1/regions");
    const seen = new Set(regions.map((r) => r.id));
    for (const id of [...this.regions.keys()]) if (!seen.has(id)) this.remove(id);
    await Promise.all(regions.map((r) => this.upsert(r)));
    if (!this.fitted) this.fitAll();
  }

  get(id) {
    const entry = this.regions.get(id);
    return entry ? entry.region : null;
  }

  name(id) {
    const region = this.get(id);
    return region ? region.name : id;
  }

  fitAll() {
    const boxes = [...this.regions.values()].filter((e) => e.region.bounds).map((e) => latLngBounds(e.region.bounds));
    if (!boxes.length) return;
    const all = boxes.reduce((acc, b) => acc.extend(b), L.latLngBounds(boxes[0].getSouthWest(), boxes[0].getNorthEast()));
    this.map.fitBounds(all, { padding: [20, 20] });
    this.fitted = true;
  }

  /** Add or update a region (from the API or the live feed). */
  async upsert(region) {
    let entry = this.regions.get(region.id);
    if (!entry) {
      entry = { region, footprint: null, tiles: null, generation: null, tilesPending: null };
      this.regions.set(region.id, entry);
    }
    entry.region = region;
    this.drawFootprint(entry);
    if (region.state === "ready") await this.refreshTiles(entry);
    this.renderList();
  }

  remove(id) {
    const entry = this.regions.get(id);
    if (!entry) return;
    if (entry.footprint) entry.footprint.remove();
    if (entry.tiles) entry.tiles.remove();
    this.regions.delete(id);
    this.renderList();
  }

  drawFootprint(entry) {
    const { region } = entry;
    if (!region.bounds) return;
    const colour = STATE_COLOURS[region.state] || "#8b96a3";
    const style = { color: colour, weight: 2, fill: region.state !== "ready", fillOpacity: 0.08,
                    className: `footprint footprint-${region.state}` };
    if (!entry.footprint) {
      entry.footprint = L.rectangle(latLngBounds(region.bounds), style).addTo(this.map);
      entry.footprint.on("click", () => this.map.fitBounds(entry.footprint.getBounds()));
    } else {
      entry.footprint.setBounds(latLngBounds(region.bounds));
      entry.footprint.setStyle(style);
      const path = entry.footprint.getElement();
      if (path) path.setAttribute("class", `${style.className} leaflet-interactive`);
    }
    entry.footprint.getElement()?.setAttribute("data-region-id", region.id);
    entry.footprint.bindTooltip(`${region.name} (${region.state})`, { className: "region-label", sticky: true });
  }

  /** Show the region's imagery; replaces the layer when a new generation was published. */
  refreshTiles(entry) {
    if (!entry.tilesPending) {
      entry.tilesPending = this.loadTiles(entry).finally(() => { entry.tilesPending = null; });
    }
    return entry.tilesPending;
  }

  async loadTiles(entry) {
    const info = await api(`/v1/regions/${entry.region.id}/tilejson.json`);
    if (entry.tiles && entry.generation === info.generation) return;
    if (entry.tiles) entry.tiles.remove();
    const [west, south, east, north] = info.bounds;
    entry.generation = info.generation;
    entry.tiles = L.tileLayer(withToken(info.tiles[0]), {
      bounds: L.latLngBounds([south, west], [north, east]),
      minZoom: info.minzoom, maxNativeZoom: info.maxzoom, maxZoom: 22,
      className: "region-tiles", tileSize: info.tile_size || 256,
    }).addTo(this.map);
    entry.tiles.getContainer()?.setAttribute("data-region-id", entry.region.id);
    entry.tiles.bringToBack();
  }

  renderList() {
    const items = [...this.regions.values()].map(({ region }) => this.listItem(region));
    this.list.replaceChildren(...(items.length ? items : [el("li", { class: "empty" }, "no region yet: add one below")]));
    const ready = [...this.regions.values()].filter((e) => e.region.state === "ready");
    for (const select of this.selects) {
      const current = select.value;
      select.replaceChildren(...ready.map(({ region }) => el("option", { value: region.id }, region.name)));
      if (ready.some((e) => e.region.id === current)) select.value = current;
    }
  }

  listItem(region) {
    const del = el("button", { class: "danger", title: "delete this region", onclick: () => this.confirmDelete(region, del) }, "delete");
    const zoom = el("button", { title: "zoom to the region", onclick: () => region.bounds && this.map.fitBounds(latLngBounds(region.bounds)) }, "zoom");
    const adapt = region.state === "ready"
      ? el("button", { class: "adapt", title: "fine-tune the encoders on this region's map (a job of several minutes)",
                       onclick: () => this.confirmAdapt(region, adapt) }, "adapt")
      : null;
    const meta = region.state === "ready"
      ? `${region.cells} cells · ${region.gsd_m?.toFixed(2)} m/px · cell ${region.cell_size_m?.toFixed(0)} m`
        + (region.adapted ? " · adapted encoders" : "")
      : region.error || "waiting for ingestion";
    const problem = region.state === "ready" && region.error ? el("div", { class: "meta error" }, region.error) : null;
    return el("li", { class: "region", dataset: { regionId: region.id, state: region.state, adapted: region.adapted ? "1" : "" } },
      el("div", { class: "title" }, el("strong", {}, region.name), badge(region.state), zoom, adapt, del),
      el("div", { class: "meta" }, meta), problem);
  }

  /** Queue an adaptation on a second click; its job then shows in the job list. */
  async confirmAdapt(region, button) {
    if (arm(button, "adapt?")) return;
    button.disabled = true;
    try {
      const created = await api(`/v1/regions/${region.id}/adapt`, { method: "POST", json: {} });
      if (this.onJob) this.onJob(created.job);
    } catch (err) {
      notify(`could not adapt ${region.name}: ${err.message}`);
    } finally {
      button.disabled = false;
    }
  }

  /** Delete on a second click (the first one arms the button for a few seconds). */
  async confirmDelete(region, button) {
    if (arm(button, "confirm?")) return;
    try {
      await api(`/v1/regions/${region.id}`, { method: "DELETE" });
      this.remove(region.id);
      if (this.onDeleted) this.onDeleted(region.id);
    } catch (err) {
      notify(`could not delete ${region.name}: ${err.message}`);
    }
  }
}

/** First click on a two-click button: show `question` for a few seconds; true when it just armed. */
function arm(button, question) {
  if (button.dataset.armed) return false;
  const label = button.textContent;
  button.dataset.armed = "1";
  button.textContent = question;
  setTimeout(() => { delete button.dataset.armed; button.textContent = label; }, 4000);
  return true;
}

/** The "add a region" form: POST /v1/regions (multipart), then follow its job. */
export function setupUpload(regions, jobs) {
  const form = document.getElementById("upload-form");
  const result = document.getElementById("upload-result");
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    const body = new FormData(form);
    for (const field of ["altitude_m_min", "altitude_m_max"]) if (!body.get(field)) body.delete(field);
    const button = form.querySelector("button");
    button.disabled = true;
    result.textContent = "uploading…";
    try {
      const created = await api("/v1/regions", { method: "POST", body });
      result.textContent = `queued as job ${created.job.id}`;
      await regions.upsert(created.region);
      jobs.upsert(created.job);
      form.reset();
    } catch (err) {
      result.textContent = "";
      result.append(el("span", { class: "error" }, err.message));
    } finally {
      button.disabled = false;
    }
  });
}
