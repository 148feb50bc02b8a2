// One experiment: its summary, live curves of fitness and module counts as generations commit
// (/api/experiments/{id}/events), its configuration, and cancel with a confirmation.

import { el, fmt, getJSON, postJSON, setText } from './app.js';
import { lineChart } from './chart.js';

const id = decodeURIComponent(location.pathname.split('/')[2] ?? '');
const path = `/api/experiments/${encodeURIComponent(id)}`;
const summary = document.getElementById('summary');
const error = document.getElementById('error');
const live = document.getElementById('live');
const cancel = document.getElementById('cancel');
const FINAL = new Set(['finished', 'cancelled', 'failed']);

let status = null;
const history = [];

function showError(message) {
  setText(error, message);
  error.hidden = !message;
}

function renderSummary() {
  const s = status;
  const facts = [
    ['name', s.name || '—'],
    ['state', s.state],
    ['controller', s.controller],
    ['seed', s.seed],
    ['population', s.population],
    ['generation', `${s.generation ?? '—'} / ${s.generations}`],
    ['best fitness so far', fmt(s.best_fitness)],
    ['evaluations', s.evaluations],
    ['evaluations per second (last 5 generations)', fmt(s.evaluations_per_second, 1)],
    ['failures', s.failures],
    ['weight', s.weight],
    ['request id', s.request_id],
    ['submitted', new Date(s.submitted_unix * 1000).toLocaleString()],
  ];
  summary.replaceChildren(...facts.flatMap(([k, v]) => [el('dt', {}, k), el('dd', { 'data-fact': k }, v)]));
  showError(s.error);
  cancel.hidden = FINAL.has(s.state);
  setText(document.getElementById('title'), `${s.id}${s.name ? ` · ${s.name}` : ''}`);
}

function renderCharts() {
  const at = (key) => history.map((g) => [g.generation, g[key]]);
  lineChart(document.getElementById('fitness-chart'), [
    { name: 'max', color: '#2459c9', points: at('max') },
    { name: 'mean', color: '#7aa2e8', points: at('mean') },
    { name: 'best so far', color: '#c2410c', points: at('best_so_far') },
  ]);
  lineChart(document.getElementById('modules-chart'), [
    { name: 'genome', color: '#0f766e', points: at('genome_modules') },
    { name: 'expressed', color: '#7c3aed', points: at('expressed_modules') },
  ]);
  document.body.dataset.generations = String(history.length);
}

function addGeneration(g) {
  const last = history.at(-1);
  if (last && g.generation <= last.generation) return;
  history.push(g);
}

async function load() {
  const detail = await getJSON(path);
  status = detail;
  setText(document.getElementById('config'), detail.config_toml);
  document.getElementById('viewer-link').href = `/viewer/${encodeURIComponent(id)}`;
  for (const g of detail.history) addGeneration(g);
  renderSummary();
  renderCharts();
  document.body.dataset.loaded = 'true';
  if (!FINAL.has(status.state)) follow();
  else setText(live, `${status.state}`);
}

function follow() {
  const next = history.length ? history.at(-1).generation + 1 : 0;
  const events = new EventSource(`${path}/events?from=${next}`);
  events.addEventListener('generation', (event) => {
    addGeneration(JSON.parse(event.data));
    renderCharts();
  });
  events.addEventListener('status', (event) => {
    status = JSON.parse(event.data);
    renderSummary();
    setText(live, FINAL.has(status.state) ? status.state : 'live');
    if (FINAL.has(status.state)) events.close();
  });
  events.addEventListener('error', () => {
    if (!FINAL.has(status?.state)) setText(live, 'reconnecting…');
  });
}

cancel.addEventListener('click', async () => {
  if (!confirm(`Cancel experiment ${id}? It stops after the episodes in flight and cannot be resumed.`)) return;
  const { ok, data } = await postJSON(`${path}/cancel`, {});
  if (!ok) {
    showError(data.error);
  } else if (!FINAL.has(status.state)) {
    // The answer is the state when the cancel was asked (still running); the event stream
    // may already have brought the final one, which it must not overwrite.
    status = data;
    renderSummary();
  }
});

load().catch((e) => showError(e.message));
