// The VNPS viewer: wires the map, the panels and the live feed together.

import { apiKey, setApiKey } from "./api.js";
import { Feed } from "./feed.js";
import { Jobs } from "./jobs.js";
import { Localizability } from "./localizability.js";
import { OneShot } from "./oneshot.js";
import { Regions, setupUpload } from "./regions.js";
import { Sessions } from "./sessions.js";
import { clearNotice, notify } from "./ui.js";

// No base map from the internet: the regions' own imagery is the map, a plain colour elsewhere.
const map = L.map("map", { zoomControl: true, minZoom: 2, worldCopyJump: true }).setView([20, 0], 2);
map.attributionControl.setPrefix('<a href="https://leafletjs.com">Leaflet</a>');
L.control.scale({ imperial: false }).addTo(map);

const regions = new Regions(map, { onDeleted: (id) => jobs.forgetRegion(id), onJob: (job) => jobs.upsert(job) });
const jobs = new Jobs(regions);
const sessions = new Sessions(map, regions);
new OneShot(map);
const localizability = new Localizability(map, regions);
setupUpload(regions, jobs);

async function loadAll() {
  try {
    await regions.load();
    await Promise.all([jobs.load(), sessions.load(), localizability.refresh()]);
    clearNotice();
  } catch (err) {
    const hint = err.status === 401 ? " Enter an API key at the top right." : "";
    notify(`${err.message}.${hint}`, { sticky: err.status === 401 });
  }
}

const status = document.getElementById("feed-status");
const feed = new Feed({
  onStatus(state, message) {
    status.dataset.state = state;
    status.textContent = state === "refused" ? `feed refused: ${message}` : `feed ${state}`;
    if (state === "refused") loadAll(); // shows why in the banner
  },
  onEvent(event) {
    if (event.type === "job") {
      jobs.upsert(event.job);
      if (event.job.kind === "localizability" && event.job.state === "succeeded") {
        localizability.refresh().catch((err) => notify(err.message));
      }
    }
    else if (event.type === "region") {
      regions.upsert(event.region).then(() => localizability.refresh()).catch((err) => notify(err.message));
    }
    else if (event.type === "region_deleted") {
      regions.remove(event.region_id);
      jobs.forgetRegion(event.region_id);
    }
    else sessions.handle(event);
  },
  onHello: loadAll, // (re)load everything each time the feed (re)connects: nothing is missed in between
});

const keyInput = document.getElementById("api-key");
keyInput.value = apiKey();
keyInput.addEventListener("change", () => {
  setApiKey(keyInput.value.trim());
  location.reload(); // tiles and the feed carry the key in their URLs
});

feed.connect();
