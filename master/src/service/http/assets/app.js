// Shared by every page: building elements from data (always as text, never as markup), the
// JSON calls with the session's CSRF token, number formats, and the logout button.

/** The session's CSRF token, which every state-changing request sends. */
export const csrf = document.querySelector('meta[name="csrf-token"]')?.content ?? '';

/**
 * An element with attributes and children; strings become text nodes, so a name such as
 * `<script>` is shown as those characters.
 */
export function el(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attributes)) {
    if (value === undefined || value === null || value === false) continue;
    node.setAttribute(name, value === true ? '' : String(value));
  }
  for (const child of children) {
    if (child === undefined || child === null) continue;
    node.append(child instanceof Node ? child : document.createTextNode(String(child)));
  }
  return node;
}

/** Replaces a node's content by text. */
export function setText(node, text) {
  node.textContent = text === undefined || text === null ? '' : String(text);
}

/** GET `url` as JSON; throws an Error with the server's message on a refusal. */
export async function getJSON(url) {
  const response = await fetch(url, { credentials: 'same-origin' });
  const data = await response.json().catch(() => ({}));
  if (!response.ok) throw new Error(data.error ?? `${url}: HTTP ${response.status}`);
  return data;
}

/** POST `body` as JSON to `url`; returns `{ ok, status, data }`. */
export async function postJSON(url, body) {
  const response = await fetch(url, {
    method: 'POST',
    credentials: 'same-origin',
    headers: { 'content-type': 'application/json', 'x-csrf-token': csrf },
    body: JSON.stringify(body),
  });
  const text = await response.text();
  let data;
  try { data = JSON.parse(text); } catch { data = { error: text || `HTTP ${response.status}` }; }
  return { ok: response.ok, status: response.status, data };
}

/** A number with `digits` decimals, or a dash. */
export function fmt(x, digits = 3) {
  return x === null || x === undefined || Number.isNaN(x) ? '—' : Number(x).toFixed(digits);
}

/** Seconds as "3 s", "4 min", "2 h". */
export function ago(seconds) {
  if (seconds === null || seconds === undefined) return '—';
  if (seconds < 90) return `${seconds.toFixed(1)} s ago`;
  if (seconds < 5400) return `${(seconds / 60).toFixed(0)} min ago`;
  return `${(seconds / 3600).toFixed(1)} h ago`;
}

/** The path of an experiment's page (ids are the service's own, encoded all the same). */
export function experimentPath(id) {
  return `/experiments/${encodeURIComponent(id)}`;
}

const logout = document.getElementById('logout');
if (logout) {
  logout.addEventListener('click', async () => {
    await fetch('/logout', { method: 'POST', headers: { 'x-csrf-token': csrf } });
    location.href = '/login';
  });
}
