// The human partner's page: live state by server-sent events, answers by POST /api/answer.
// No build step and no library: plain DOM and SVG.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const TOKEN = new URLSearchParams(window.location.search).get("token");
const QS = TOKEN ? "?token=" + encodeURIComponent(TOKEN) : "";
const BLOCK_COLOURS = ["#d1495b", "#2e86ab", "#edae49", "#66a182", "#8e6c8a"];

const page = {
  state: null,
  queryId: null,
  chain: [],
  deadline: null,
  sending: false,
  accepted: null, // the last answer the run accepted: {query, kind, proposed}
  acceptedSeen: null, // the id of the last one the run's state reported
  captions: new Map(), // Fetch: configuration code -> its text, to name an accepted answer
};

function $(id) { return document.getElementById(id); }

function svg(tag, attrs, parent) {
  const node = document.createElementNS(SVG_NS, tag);
  for (const [key, value] of Object.entries(attrs || {})) node.setAttribute(key, value);
  if (parent) parent.appendChild(node);
  return node;
}

function html(tag, attrs, parent) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs || {})) {
    if (key === "text") node.textContent = value;
    else node.setAttribute(key, value);
  }
  if (parent) parent.appendChild(node);
  return node;
}

// ---------------------------------------------------------------------------------------------- answers

async function submit(answer) {
  const query = page.state && page.state.query;
  if (!query || page.sending) return;
  page.sending = true;
  $("error").textContent = "";
  try {
    const response = await fetch("api/answer" + QS, {
      method: "POST",
      headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ query: query.id, answer: answer }),
    });
    let body = {};
    try { body = await response.json(); } catch (err) { body = {}; }
    if (!response.ok) {
      $("error").textContent = "Refused (" + response.status + "): " + (body.detail || response.statusText);
    } else {
      page.accepted = { query: body.query, kind: body.kind, proposed: body.proposed };
      page.chain = [];
      render();
    }
  } catch (err) {
    $("error").textContent = "Could not reach the run: " + err;
  } finally {
    page.sending = false;
  }
}

// The run's confirmation: the last accepted answer stays shown, also once the next query has opened.
function answerText(accepted) {
  const proposed = accepted.proposed;
  if (Array.isArray(proposed)) return "the beyond chain " + proposed.join(" → ");
  const maze = page.state && page.state.world && page.state.world.kind === "maze";
  const caption = page.captions.get(String(proposed));
  const what = maze ? "cell " + proposed : caption ? "“" + caption + "”" : "configuration " + proposed;
  return what + " as the " + accepted.kind + " goal";
}

function renderAccepted() {
  const accepted = page.accepted;
  $("accepted").hidden = !accepted;
  document.body.dataset.accepted = accepted ? accepted.query : "";
  if (accepted) {
    $("accepted").textContent = "✓ Accepted by the run: " + answerText(accepted) + " (query " + accepted.query + ").";
  }
}

function showWhy(text) {
  $("why").hidden = !text;
  $("why").textContent = text || "";
}

function cellList(cells) {
  const names = cells.map(String);
  return names.length === 1 ? names[0] : names.slice(0, -1).join(", ") + " and " + names[names.length - 1];
}

// Known cells among the next beyond cells, and why the partner offers them.
function knownBeyondReason(state, offered) {
  const known = new Set((state.agent && state.agent.known) || []);
  const knownOffered = offered.filter((cell) => known.has(cell));
  if (!knownOffered.length) return "";
  const rule = "the partner's walk leaves out only the cells the agent has already reached in one go from " +
    "the frontier, cell " + state.query.frontier + " (the authors' rule), so ";
  if (knownOffered.length === offered.length) {
    return (offered.length === 1 ? "The only cell you can click next (" : "Every cell you can click next (") +
      cellList(offered) + ") is already known to the agent: " + rule + "these are consolidation goals.";
  }
  return (knownOffered.length === 1 ? "Cell " : "Cells ") + cellList(knownOffered) +
    (knownOffered.length === 1 ? " is" : " are") + " already known to the agent (coloured) and still offered: " +
    rule + "known cells come as consolidation goals.";
}

// ------------------------------------------------------------------------------------------------- maze

function beyondOptions(world, query, chain) {
  const allowed = new Set(query.allowed);
  const last = chain.length ? chain[chain.length - 1] : query.frontier;
  const neighbours = world.neighbours[String(last)] || [];
  return neighbours.filter((c) => allowed.has(c) && !chain.includes(c) && c !== query.frontier);
}

function chainComplete(world, query, chain) {
  if (!chain.length) return false;
  return chain.length >= query.length || beyondOptions(world, query, chain).length === 0;
}

function heatColour(visits, most) {
  if (!visits) return "#ffffff";
  const t = Math.log1p(visits) / Math.log1p(Math.max(most, 1));
  const r = 255;
  const g = Math.round(244 - 160 * t);
  const b = Math.round(214 - 190 * t);
  return "rgb(" + r + "," + g + "," + b + ")";
}

function renderMaze(state) {
  const world = state.world;
  const agent = state.agent || {};
  const query = state.query;
  const size = 38;
  const rows = world.grid.length;
  const cols = world.grid[0].length;
  const root = $("world");
  root.replaceChildren();
  html("h2", { text: "The maze (" + world.name + ")" }, root);
  const picture = svg("svg", {
    class: "maze",
    viewBox: "0 0 " + cols * size + " " + rows * size,
    width: cols * size,
    height: rows * size,
    id: "maze",
  }, root);
  // row 0 of the grid is the lowest y, drawn at the bottom as in the project's heat maps
  const top = (row) => (rows - 1 - row) * size;
  for (let r = 0; r < rows; r++) {
    for (let c = 0; c < cols; c++) {
      if (world.grid[r][c] === "#") {
        svg("rect", { class: "wall", x: c * size, y: top(r), width: size, height: size }, picture);
      }
    }
  }
  const visits = new Map((agent.visits || []).map(([cell, n]) => [cell, n]));
  const known = new Set(agent.known || []);
  const most = Math.max(0, ...visits.values());
  let options = new Set();
  let chain = [];
  if (query && query.kind === "frontier") options = new Set(query.options);
  if (query && query.kind === "beyond") {
    chain = page.chain;
    if (!chainComplete(world, query, chain)) options = new Set(beyondOptions(world, query, chain));
  }
  const position = new Map();
  for (const [cell, r, c] of world.cells) {
    position.set(cell, [c * size + size / 2, top(r) + size / 2]);
    const classes = ["cell"];
    if (!known.has(cell) && !visits.get(cell)) classes.push("unknown");
    if (options.has(cell)) classes.push("option");
    if (chain.includes(cell)) classes.push("chain");
    const rect = svg("rect", {
      class: classes.join(" "),
      x: c * size + 1, y: top(r) + 1, width: size - 2, height: size - 2,
      "data-cell": cell,
      fill: known.has(cell) || visits.get(cell) ? heatColour(visits.get(cell) || 0, most) : "",
    }, picture);
    const title = svg("title", {}, rect);
    title.textContent = "cell " + cell + ": reached " + (visits.get(cell) || 0) + " times";
    if (options.has(cell)) rect.addEventListener("click", () => chooseCell(cell));
    const dark = (visits.get(cell) || 0) > 0.6 * most && most > 0;
    const label = svg("text", { class: dark ? "label dark" : "label", x: c * size + 3, y: top(r) + 11 }, picture);
    label.textContent = cell;
  }
  const [sx, sy] = position.get(world.start);
  svg("text", { class: "start", x: sx + 6, y: sy + 14 }, picture).textContent = "S";
  chain.forEach((cell, i) => {
    const [x, y] = position.get(cell);
    svg("text", { class: "order", x: x - 4, y: y + 5 }, picture).textContent = i + 1;
  });
  for (const cell of agent.chains || []) {
    if (!position.has(cell)) continue;
    const [x, y] = position.get(cell);
    svg("circle", { class: "chain-dot", cx: x, cy: y, r: 5 }, picture);
  }
  if (query && position.has(query.at)) {
    const [x, y] = position.get(query.at);
    svg("circle", { class: "agent", cx: x, cy: y, r: 8, id: "agent" }, picture);
  }
  html("p", {
    class: "legend",
    text: "Colour: how often the agent reached a cell (grey: never). Blue disc: the asking agent; " +
      "faint discs: its other chains. Green outline: a cell you may choose.",
  }, root);
}

function chooseCell(cell) {
  const query = page.state && page.state.query;
  if (!query) return;
  if (query.kind === "frontier") {
    submit(cell);
    return;
  }
  page.chain = page.chain.concat([cell]);
  render();
}

// ------------------------------------------------------------------------------------------------ Fetch

function layoutBlocks(config, n) {
  const supports = Array.from({ length: n }, () => []);
  for (const [a, b] of config.above) supports[a].push(b);
  const level = new Array(n).fill(0);
  for (let pass = 0; pass < n; pass++) {
    for (let i = 0; i < n; i++) {
      if (supports[i].length) level[i] = 1 + Math.max(...supports[i].map((j) => level[j]));
    }
  }
  const held = [];
  for (let i = 0; i < n; i++) if (!supports[i].length && !config.on_table[i]) held.push(i);
  const ground = [];
  for (let i = 0; i < n; i++) if (!supports[i].length && config.on_table[i]) ground.push(i);
  // ground blocks in groups: close to each other or under the same block, each group side by side
  const parent = Array.from({ length: n }, (_, i) => i);
  const find = (i) => (parent[i] === i ? i : (parent[i] = find(parent[i])));
  const link = (a, b) => { parent[find(a)] = find(b); };
  const onGround = new Set(ground);
  for (const [a, b] of config.close) if (onGround.has(a) && onGround.has(b)) link(a, b);
  for (let i = 0; i < n; i++) {
    const base = supports[i].filter((j) => onGround.has(j));
    for (let k = 1; k < base.length; k++) link(base[0], base[k]);
  }
  const groups = new Map();
  for (const i of ground) {
    const key = find(i);
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(i);
  }
  const x = new Array(n).fill(0);
  let cursor = 0;
  for (const members of groups.values()) {
    for (const i of members) { x[i] = cursor; cursor += 1.08; }
    cursor += 0.9;
  }
  for (let depth = 1; depth <= n; depth++) {
    for (let i = 0; i < n; i++) {
      if (level[i] === depth && supports[i].length) {
        x[i] = supports[i].reduce((sum, j) => sum + x[j], 0) / supports[i].length;
      }
    }
  }
  for (const i of held) { x[i] = cursor; cursor += 1.5; }
  const width = Math.max(cursor - 0.9, 1);
  return { level, held, x, width };
}

function drawConfiguration(config, n) {
  const unit = 22;
  const { level, held, x, width } = layoutBlocks(config, n);
  const height = Math.max(...level, held.length ? 3 : 0) + 1.8;
  const picture = svg("svg", {
    class: "blocks",
    viewBox: "-10 0 " + (width * unit + 20) + " " + (height * unit + 6),
    width: width * unit + 20,
    height: height * unit + 6,
  });
  const floor = height * unit;
  svg("line", { class: "ground", x1: -8, x2: width * unit + 8, y1: floor, y2: floor }, picture);
  const centre = (i) => {
    const lift = held.includes(i) ? 2.2 : level[i];
    return [x[i] * unit + unit / 2, floor - lift * unit - unit / 2];
  };
  const stacked = new Set(config.above.map(([a, b]) => Math.min(a, b) + "-" + Math.max(a, b)));
  for (const [a, b] of config.close) {
    if (stacked.has(Math.min(a, b) + "-" + Math.max(a, b))) continue;
    const [ax, ay] = centre(a);
    const [bx, by] = centre(b);
    const lift = Math.max(10, Math.abs(ax - bx) / 3);
    const mid = (ax + bx) / 2;
    const peak = Math.min(ay, by) - unit / 2 - lift;
    svg("path", { class: "close", d: "M" + ax + " " + (ay - unit / 2) + " Q" + mid + " " + peak + " " + bx + " " + (by - unit / 2) }, picture);
  }
  for (let i = 0; i < n; i++) {
    const [cx, cy] = centre(i);
    svg("rect", {
      class: held.includes(i) ? "block held" : "block",
      x: cx - unit / 2, y: cy - unit / 2, width: unit, height: unit, rx: 2,
      fill: BLOCK_COLOURS[i % BLOCK_COLOURS.length],
    }, picture);
    svg("text", { class: "id", x: cx - 3.5, y: cy + 4 }, picture).textContent = i;
  }
  return picture;
}

function configurationCard(config, n, classes) {
  const card = html(classes.includes("option") ? "button" : "div", { class: ["config", ...classes].join(" ") });
  card.setAttribute("data-code", String(config.code));
  card.appendChild(drawConfiguration(config, n));
  html("span", { class: "caption", text: config.text }, card);
  if (config.visits !== undefined) html("span", { class: "count", text: "reached " + config.visits + "×" }, card);
  return card;
}

function renderFetch(state) {
  const world = state.world;
  const agent = state.agent || {};
  const query = state.query;
  const n = world.n_blocks;
  const root = $("world");
  root.replaceChildren();
  const at = query && query.at_configuration;
  html("h2", { text: "Fetch, " + n + " blocks" + (at ? ": where the agent is" : "") }, root);
  if (at) html("div", { class: "gallery" }, root).appendChild(configurationCard(at, n, ["where"]));
  html("p", {
    class: "legend",
    text: "Side view: blocks on the table or stacked; dashed outline: held in the air; " +
      "red dashed arc: two blocks close to each other.",
  }, root);
  const choices = $("choices");
  const list = $("choice-list");
  list.replaceChildren();
  choices.hidden = !query;
  if (query) {
    $("choices-title").textContent = query.kind === "frontier"
      ? "Choose a frontier configuration (one the agent has reached)"
      : query.consolidation
        ? "Every configuration one step from here is already reached: choose one to consolidate"
        : "Choose a configuration just beyond (one step from where the agent is, not reached yet)";
    for (const option of query.options) {
      page.captions.set(String(option.code), option.text);
      const card = configurationCard(option, n, ["option"]);
      card.addEventListener("click", () => submit(option.code));
      list.appendChild(card);
    }
  }
  const known = $("known");
  const knownList = $("known-list");
  knownList.replaceChildren();
  known.hidden = false;
  const shown = agent.known || [];
  $("known-title").textContent = "What the agent can do: " + (agent.n_known || 0) + " configurations reached" +
    (shown.length < (agent.n_known || 0) ? " (the " + shown.length + " most reached shown)" : "");
  for (const config of shown) knownList.appendChild(configurationCard(config, n, []));
}

// ------------------------------------------------------------------------------------------------ frame

function renderQuestion(state) {
  const query = state.query;
  const controls = $("controls");
  showWhy("");
  if (!query) {
    $("prompt").textContent = state.stopped ? "The run has stopped." : "Waiting for the agent to ask…";
    $("hint").textContent = state.capped
      ? "You have answered the most queries this run allows; the simulated partner answers the rest."
      : "The page updates by itself when the agent asks.";
    controls.hidden = true;
    return;
  }
  const maze = state.world.kind === "maze";
  if (query.kind === "frontier") {
    $("prompt").textContent = maze
      ? "Pick a frontier cell: one the agent knows, from which it can go further."
      : "Pick a frontier configuration: one the agent has reached, from which it can go further.";
    $("hint").textContent = maze
      ? "Click one of the cells outlined in green (" + query.options.length + " allowed)."
      : "Click one of the configurations outlined in green (" + query.options.length + " allowed).";
    controls.hidden = true;
    return;
  }
  if (!maze) {
    $("prompt").textContent = "The agent reached the frontier. Pick a goal just beyond it.";
    $("hint").textContent = "Click one of the configurations outlined in green (" + query.options.length +
      " allowed).";
    if (query.consolidation) {
      showWhy("Every configuration one step from where the agent is (in the partner's goal space) has " +
        "already been reached, so the partner offers them all: these are consolidation goals, practice " +
        "on what the agent can already do.");
    }
    controls.hidden = true;
    return;
  }
  const complete = chainComplete(state.world, query, page.chain);
  $("prompt").textContent = "The agent is at cell " + query.frontier + ". Show it a way beyond, cell by cell.";
  $("hint").textContent = complete
    ? "The chain is complete (" + page.chain.length + " cells): send it."
    : "Click the next cell (outlined in green); " + (query.length - page.chain.length) +
      " more at most. The chain ends when it has " + query.length + " cells or no cell fits.";
  showWhy(complete ? "" : knownBeyondReason(state, beyondOptions(state.world, query, page.chain)));
  controls.hidden = false;
  $("send").disabled = !complete;
  $("undo").disabled = page.chain.length === 0;
}

function renderCounters(state) {
  $("counters").textContent = "answered by you: " + state.human_answers + " / " + state.max_human_answers +
    " · by the simulated partner: " + state.fallback_answers +
    (state.agent && state.agent.episode !== undefined ? " · episode " + state.agent.episode : "");
  $("notice").textContent = state.notice || $("notice").textContent;
}

function render() {
  const state = page.state;
  if (!state) return;
  renderCounters(state);
  renderQuestion(state);
  if (state.world && state.world.kind === "maze") renderMaze(state);
  else if (state.world && state.world.kind) renderFetch(state);
  renderAccepted(); // after renderFetch, which learns the captions of the configurations
}

function tick() {
  const query = page.state && page.state.query;
  if (!query || page.deadline === null) {
    $("countdown").textContent = "";
    return;
  }
  const left = Math.max(0, (page.deadline - Date.now()) / 1000);
  $("countdown").textContent = Math.ceil(left) + " s left in this cycle; then the simulated partner answers.";
}

function receive(state) {
  const query = state.query;
  const id = query ? query.id : null;
  if (id !== page.queryId) {
    page.chain = [];
    page.queryId = id;
    if (id) { $("error").textContent = ""; $("notice").textContent = ""; }
  }
  page.deadline = query ? Date.now() + query.seconds_left * 1000 : null;
  if (state.accepted && state.accepted.query !== page.acceptedSeen) {
    page.accepted = state.accepted; // accepted by the run, also when answered from another page
    page.acceptedSeen = state.accepted.query;
  }
  page.state = state;
  document.body.dataset.query = id || "";
  document.body.dataset.kind = query ? query.kind : "";
  document.body.dataset.at = query && query.at !== undefined ? String(query.at) : "";
  render();
  tick();
}

function connect() {
  const events = new EventSource("api/events" + QS);
  events.onopen = () => {
    $("status").textContent = "connected to the run";
    $("status").className = "status live";
  };
  events.onmessage = (event) => {
    const state = JSON.parse(event.data);
    receive(state);
    if (state.stopped) {
      $("status").textContent = "the run has stopped";
      $("status").className = "status down";
      events.close();
    }
  };
  events.onerror = () => {
    if (page.state && page.state.stopped) return;
    $("status").textContent = "connection lost; retrying…";
    $("status").className = "status down";
  };
}

$("send").addEventListener("click", () => { if (page.chain.length) submit(page.chain.slice()); });
$("undo").addEventListener("click", () => { page.chain = page.chain.slice(0, -1); render(); });
setInterval(tick, 250);
connect();
