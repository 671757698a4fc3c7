// Small DOM helpers shared by the panels.

/** Create an element: el("li", {class: "x", dataset: {id: 1}}, "text", child). */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs)) {
    if (value === undefined || value === null) continue;
    if (name === "dataset") Object.assign(node.dataset, value);
    else if (name.startsWith("on")) node.addEventListener(name.slice(2), value);
    else node.setAttribute(name, value);
  }
  for (const child of children) {
    if (child !== null && child !== undefined) node.append(child);
  }
  return node;
}

/** A <dl> of label/value pairs, skipping missing values. */
export function facts(pairs) {
  const dl = el("dl");
  for (const [label, value] of pairs) {
    if (value === null || value === undefined || value === "") continue;
    dl.append(el("dt", {}, label), el("dd", {}, String(value)));
  }
  return dl;
}

export function fixed(value, digits) {
  return typeof value === "number" && Number.isFinite(value) ? value.toFixed(digits) : null;
}

export function badge(state) {
  return el("span", { class: "badge", dataset: { state } }, state);
}

let noticeTimer = null;

/** Show a message in the banner under the top bar (errors go here, not to the console). */
export function notify(message, { sticky = false } = {}) {
  const box = document.getElementById("notice");
  box.textContent = message;
  box.hidden = false;
  clearTimeout(noticeTimer);
  if (!sticky) noticeTimer = setTimeout(() => { box.hidden = true; }, 8000);
}

export function clearNotice() {
  document.getElementById("notice").hidden = true;
}
