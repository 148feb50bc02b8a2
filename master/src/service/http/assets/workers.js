// The workers page: the pool's workers, refreshed every two seconds.

import { ago, el, getJSON, setText } from './app.js';

const body = document.querySelector('#workers tbody');
const none = document.getElementById('none');

async function refresh() {
  try {
    const workers = await getJSON('/api/workers');
    body.replaceChildren(...workers.map((w) => el('tr', { 'data-address': w.address },
      el('td', {}, w.address),
      el('td', { class: 'num' }, w.threads),
      el('td', { class: 'num' }, w.jobs_done),
      el('td', { class: 'num' }, w.failed_evaluations),
      el('td', { class: 'num' }, w.lost_sessions),
      el('td', { class: 'num' }, w.pace.toFixed(1) + (w.slow ? ' (slow)' : '')),
      el('td', {}, ago(w.joined_seconds_ago)),
      el('td', {}, w.last_heartbeat_seconds_ago === null ? 'dialled (no heartbeat)' : ago(w.last_heartbeat_seconds_ago)),
    )));
    none.hidden = workers.length > 0;
    document.body.dataset.loaded = 'true';
  } catch (e) {
    none.hidden = false;
    setText(none, e.message);
  }
}

refresh();
setInterval(refresh, 2000);
