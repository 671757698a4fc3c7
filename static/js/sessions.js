// Streaming sessions, live and recently closed (the server keeps closed ones a while, so they survive a page
// reload): each track as a polyline, the current position with its uncertainty circle and heading arrow,
// coloured by tracking state, and a side-panel card with the latest fix, the GNSS check a bridge reported,
// and the track's exports (GeoJSON, GPX, KML).

import { api, withToken } from "./api.js";
import { badge, el, facts, fixed } from "./ui.js";

const COLOURS = { initializing: "#f2b21c", tracking: "#22c55e", lost: "#ef4444", closed: "#8b96a3" };

function arrowIcon(heading, colour) {
  // a chevron just ahead of the position dot, so the dot stays visible
  const svg = `<svg viewBox="-20 -20 40 40"><path d="M0,-19 L7,-8 L0,-11 L-7,-8 Z" fill="${colour}"
    transform="rotate(${heading.toFixed(1)})"/></svg>`;
  return L.divIcon({ className: "heading-arrow", html: svg, iconSize: [40, 40], iconAnchor: [20, 20] });
}

export class Sessions {
  constructor(map, regions) {
    this.map = map;
    this.regions = regions;
    this.sessions = new Map(); // id -> entry
    this.list = document.getElementById("sessions");
    this.renderQueued = false;
  }

  /** Live and recently closed sessions with their tracks so far. */
  async load() {
    const summaries = await api("/v1/sessions");
    await Promise.all(summaries.map(async (s) => {
      const entry = this.ensure(s.id, s.region_id);
      entry.state = s.live ? s.state : "closed";
      entry.live = s.live;
      entry.frames = s.frames;
      entry.gnss = s.gnss ? s.gnss.state : entry.gnss;
      const track = await api(`/v1/sessions/${s.id}/track`);
      const line = track.features.find((f) => f.properties.kind === "track");
      const point = track.features.find((f) => f.properties.kind === "position");
      entry.points = line ? line.geometry.coordinates.map(([lon, lat]) => [lat, lon]) : [];
      if (point) {
        const p = point.properties;
        entry.last = { ...entry.last, lat: point.geometry.coordinates[1], lon: point.geometry.coordinates[0],
                       confidence: p.confidence, heading_deg: p.heading_deg, uncertainty_m: p.uncertainty_m, t: p.t };
      }
      this.draw(entry);
    }));
    this.scheduleRender();
  }

  ensure(id, regionId) {
    let entry = this.sessions.get(id);
    if (!entry) {
      entry = { id, regionId, state: "initializing", live: true, frames: 0, points: [], last: null, layers: null,
                gnss: null };
      this.sessions.set(id, entry);
    }
    return entry;
  }

  handle(event) {
    if (event.type === "session_open") {
      this.ensure(event.session_id, event.region_id);
    } else if (event.type === "fix") {
      this.onFix(event);
    } else if (event.type === "gnss") {
      this.ensure(event.session_id, event.region_id).gnss = event.state;
    } else if (event.type === "session_closed") {
      const entry = this.ensure(event.session_id, event.region_id);
      entry.live = false;
      entry.state = "closed";
      this.draw(entry);
    }
    this.scheduleRender();
  }

  onFix(fix) {
    const entry = this.ensure(fix.session_id, fix.region_id);
    entry.state = fix.status; // the stream's tracking state: initializing / tracking / lost
    entry.frames = Math.max(entry.frames + 1, (fix.seq ?? 0) + 1);
    entry.last = fix;
    if (fix.lat !== null && fix.lon !== null) {
      const first = entry.points.length === 0;
      entry.points.push([fix.lat, fix.lon]);
      if (first && !this.map.getBounds().contains([fix.lat, fix.lon])) this.map.panTo([fix.lat, fix.lon]);
    }
    this.draw(entry);
  }

  draw(entry) {
    const colour = COLOURS[entry.state] || COLOURS.closed;
    if (!entry.layers) {
      entry.layers = {
        line: L.polyline([], { color: colour, weight: 3, opacity: 0.9, className: "track" }).addTo(this.map),
        circle: null, dot: null, arrow: null,
      };
    }
    const { layers } = entry;
    if (layers.line.getLatLngs().length !== entry.points.length) {
      if (layers.line.getLatLngs().length === entry.points.length - 1) layers.line.addLatLng(entry.points.at(-1));
      else layers.line.setLatLngs(entry.points);
    }
    layers.line.setStyle({ color: colour, dashArray: entry.live ? null : "6 6" });
    layers.line.getElement()?.setAttribute("data-session-id", entry.id);
    layers.line.getElement()?.setAttribute("data-state", entry.state);
    const last = entry.last;
    if (!last || last.lat === null || last.lon === null || last.lat === undefined) return;
    const at = [last.lat, last.lon];
    const radius = last.uncertainty_m || 0;
    if (!layers.circle) {
      layers.circle = L.circle(at, { radius, color: colour, weight: 1, fillOpacity: 0.12, className: "uncertainty" }).addTo(this.map);
      layers.dot = L.circleMarker(at, { radius: 5, color: "#0b0f14", weight: 1.5, fillColor: colour, fillOpacity: 1, className: "position" })
        .addTo(this.map);
    }
    layers.circle.setLatLng(at).setRadius(radius).setStyle({ color: colour });
    layers.dot.setLatLng(at).setStyle({ fillColor: colour });
    layers.dot.getElement()?.setAttribute("data-session-id", entry.id);
    const label = `session ${entry.id}: ${entry.state}`;
    if (layers.dot.getTooltip()) layers.dot.setTooltipContent(label);
    else layers.dot.bindTooltip(label);
    if (typeof last.heading_deg === "number") {
      if (!layers.arrow) layers.arrow = L.marker(at, { interactive: false, keyboard: false }).addTo(this.map);
      layers.arrow.setLatLng(at).setIcon(arrowIcon(last.heading_deg, colour));
    }
  }

  zoomTo(id) {
    const entry = this.sessions.get(id);
    if (!entry || !entry.points.length) return;
    const bounds = L.latLngBounds(entry.points);
    if (entry.layers && entry.layers.circle) bounds.extend(entry.layers.circle.getBounds());
    this.map.fitBounds(bounds.pad(0.3), { maxZoom: 16 });
  }

  clear(id) {
    const entry = this.sessions.get(id);
    if (!entry) return;
    for (const layer of Object.values(entry.layers || {})) if (layer) layer.remove();
    this.sessions.delete(id);
    this.scheduleRender();
  }

  scheduleRender() {
    if (this.renderQueued) return;
    this.renderQueued = true;
    requestAnimationFrame(() => {
      this.renderQueued = false;
      this.render();
    });
  }

  render() {
    const entries = [...this.sessions.values()].sort((a, b) => Number(b.live) - Number(a.live));
    if (!entries.length) {
      this.list.replaceChildren(el("li", { class: "empty" }, "no stream yet"));
      return;
    }
    this.list.replaceChildren(...entries.map((e) => this.card(e)));
  }

  card(entry) {
    const last = entry.last || {};
    const position = last.lat !== null && last.lat !== undefined ? `${fixed(last.lat, 6)}, ${fixed(last.lon, 6)}` : "no fix yet";
    const zoom = el("button", { class: "zoom-track", title: "zoom to the track", onclick: () => this.zoomTo(entry.id) }, "zoom");
    const clear = entry.live ? null : el("button", { onclick: () => this.clear(entry.id) }, "clear");
    const base = `/v1/sessions/${encodeURIComponent(entry.id)}`;
    const exports = el("div", { class: "exports" }, "track: ",
      ...[["GeoJSON", "track", "geojson"], ["GPX", "track.gpx", "gpx"], ["KML", "track.kml", "kml"]].flatMap(
        ([label, path, ext], i) => [i ? " · " : "", el("a", { href: withToken(`${base}/${path}`),
          download: `vnps-${entry.id}.${ext}`, dataset: { format: ext } }, label)]));
    return el("li", { class: "session", dataset: { sessionId: entry.id, state: entry.state, live: String(entry.live) } },
      el("div", { class: "title" }, el("strong", {}, `${entry.id} · ${this.regions.name(entry.regionId)}`),
        badge(entry.state), zoom, clear),
      facts([
        ["position", position],
        ["frames", entry.frames],
        ["confidence", fixed(last.confidence, 2)],
        ["uncertainty", last.uncertainty_m ? `${fixed(last.uncertainty_m, 1)} m` : null],
        ["heading", typeof last.heading_deg === "number" ? `${fixed(last.heading_deg, 0)}°` : null],
        ["latency", typeof last.latency_ms === "number" ? `${fixed(last.latency_ms, 0)} ms` : null],
        ["match", last.match],
        ["GNSS", entry.gnss],
      ]), exports);
  }
}
