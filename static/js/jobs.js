// Ingestion and adaptation jobs with live progress bars (updated from the feed, never polled by the browser).

import { api } from "./api.js";
import { badge, el } from "./ui.js";

const SHOWN = 12;

export class Jobs {
  constructor(regions) {
    this.regions = regions;
    this.jobs = new Map(); // id -> job
    this.list = document.getElementById("jobs");
    this.allowed = true;
  }

  async load() {
    try {
      const jobs = await api("/v1/jobs");
      this.jobs = new Map(jobs.map((j) => [j.id, j]));
      this.allowed = true;
    } catch (err) {
      if (err.status !== 403) throw err;
      this.allowed = false; // a station key: jobs are for operators
    }
    this.render();
  }

  upsert(job) {
    this.jobs.set(job.id, job);
    this.render();
  }

  /** Drop the jobs of a deleted region (the server deletes them with it). */
  forgetRegion(regionId) {
    for (const [id, job] of this.jobs) if (job.region_id === regionId) this.jobs.delete(id);
    this.render();
  }

  render() {
    if (!this.allowed) {
      this.list.replaceChildren(el("li", { class: "empty" }, "jobs need an operator key"));
      return;
    }
    const jobs = [...this.jobs.values()].sort((a, b) => b.created_at.localeCompare(a.created_at)).slice(0, SHOWN);
    if (!jobs.length) {
      this.list.replaceChildren(el("li", { class: "empty" }, "no job yet"));
      return;
    }
    this.list.replaceChildren(...jobs.map((job) => this.item(job)));
  }

  item(job) {
    const percent = Math.round(job.progress * 100);
    const text = job.state === "failed" ? job.error : job.message;
    return el("li", { class: "job", dataset: { jobId: job.id, state: job.state, progress: job.progress } },
      el("div", { class: "title" }, el("strong", {}, `${job.kind} · ${this.regions.name(job.region_id)}`),
        badge(job.state), el("span", { class: "percent" }, `${percent}%`)),
      el("div", { class: "progress", role: "progressbar", "aria-valuenow": percent, "aria-valuemin": 0, "aria-valuemax": 100 },
        el("div", { style: `width: ${percent}%` })),
      text ? el("div", { class: job.state === "failed" ? "meta error" : "meta" }, text) : null);
  }
}
