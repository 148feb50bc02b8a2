// The experiments page: every experiment, sortable by any column and filtered by state, kept
// current by the service's event stream (/api/events).

import { el, experimentPath, fmt, setText } from './app.js';

const body = document.querySelector('#experiments tbody');
const filter = document.getElementById('state-filter');
const count = document.getElementById('count');
const live = document.getElementById('live');
const headers = [...document.querySelectorAll('#experiments th[data-key]')];

let experiments = [];
let sortKey = 'id';
let ascending = true;

function compare(a, b) {
  const x = a[sortKey];
  const y = b[sortKey];
  if (x === y) return a.id < b.id ? -1 : 1;
  if (x === null || x === undefined) return 1;
  if (y === null || y === undefined) return -1;
  const order = typeof x === 'number' ? x - y : String(x).localeCompare(String(y));
  return ascending ? order : -order;
}

function row(e) {
  return el('tr', { 'data-id': e.id, 'data-state': e.state },
    el('td', {}, el('a', { href: experimentPath(e.id) }, e.id)),
    el('td', { class: 'name' }, e.name),
    el('td', {}, e.controller),
    el('td', {}, el('span', { class: `state ${e.state}` }, e.state)),
    el('td', { class: 'num generation' }, `${e.generation ?? '—'} / ${e.generations}`),
    el('td', { class: 'num' }, fmt(e.best_fitness)),
    el('td', { class: 'num' }, fmt(e.evaluations_per_second, 1)),
    el('td', { class: 'num' }, e.failures),
  );
}

function render() {
  const state = filter.value;
  const shown = experiments.filter((e) => !state || e.state === state).sort(compare);
  body.replaceChildren(...shown.map(row));
  setText(count, `${shown.length} of ${experiments.length} experiments`);
  for (const th of headers) {
    th.setAttribute('aria-sort', th.dataset.key === sortKey ? (ascending ? 'ascending' : 'descending') : 'none');
  }
}

for (const th of headers) {
  th.addEventListener('click', () => {
    if (sortKey === th.dataset.key) ascending = !ascending;
    else { sortKey = th.dataset.key; ascending = true; }
    render();
  });
}
filter.addEventListener('change', render);

const events = new EventSource('/api/events');
events.addEventListener('experiments', (event) => {
  experiments = JSON.parse(event.data);
  render();
  setText(live, `live · updated ${new Date().toLocaleTimeString()}`);
  if (!document.body.dataset.loaded) {
    // When the list was first on screen, for the page-load benchmark.
    document.body.dataset.loadedMs = performance.now().toFixed(1);
    document.body.dataset.loaded = 'true';
  }
});
events.addEventListener('error', () => setText(live, 'reconnecting…'));
