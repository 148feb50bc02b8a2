// Line charts as SVG, drawn here (no library): one chart per figure, series of [x, y] points.

const NS = 'http://www.w3.org/2000/svg';
const WIDTH = 560;
const HEIGHT = 280;
const PAD = { left: 52, right: 12, top: 26, bottom: 30 };

function svgEl(tag, attributes, text) {
  const node = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attributes)) node.setAttribute(k, String(v));
  if (text !== undefined) node.textContent = String(text);
  return node;
}

/** Round tick values covering [lo, hi]. */
function ticks(lo, hi, count) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const step = 10 ** Math.floor(Math.log10(raw));
  const nice = [1, 2, 5, 10].map((m) => m * step).find((s) => s >= raw) ?? raw;
  const out = [];
  for (let v = Math.ceil(lo / nice) * nice; v <= hi + 1e-9; v += nice) out.push(v);
  return out;
}

/**
 * Draws `series` ({ name, color, points: [[x, y], ...] }) into `svg`, replacing what was there.
 */
export function lineChart(svg, series, { xLabel = 'generation' } = {}) {
  svg.replaceChildren();
  svg.setAttribute('viewBox', `0 0 ${WIDTH} ${HEIGHT}`);
  const all = series.flatMap((s) => s.points).filter(([, y]) => y !== null && Number.isFinite(y));
  if (all.length === 0) {
    svg.append(svgEl('text', { x: WIDTH / 2, y: HEIGHT / 2, 'text-anchor': 'middle' }, 'no committed generation yet'));
    return;
  }
  const xs = all.map(([x]) => x);
  const ys = all.map(([, y]) => y);
  const x0 = Math.min(...xs);
  const x1 = Math.max(...xs, x0 + 1);
  let y0 = Math.min(0, ...ys);
  let y1 = Math.max(...ys);
  if (y1 <= y0) y1 = y0 + 1;
  const px = (x) => PAD.left + ((x - x0) / (x1 - x0)) * (WIDTH - PAD.left - PAD.right);
  const py = (y) => HEIGHT - PAD.bottom - ((y - y0) / (y1 - y0)) * (HEIGHT - PAD.top - PAD.bottom);
  for (const t of ticks(y0, y1, 5)) {
    svg.append(svgEl('line', { class: 'grid', x1: PAD.left, x2: WIDTH - PAD.right, y1: py(t), y2: py(t) }));
    svg.append(svgEl('text', { x: PAD.left - 6, y: py(t) + 4, 'text-anchor': 'end' }, +t.toFixed(6)));
  }
  for (const t of ticks(x0, x1, 6)) {
    svg.append(svgEl('text', { x: px(t), y: HEIGHT - PAD.bottom + 16, 'text-anchor': 'middle' }, +t.toFixed(6)));
  }
  svg.append(svgEl('line', { class: 'axis', x1: PAD.left, x2: PAD.left, y1: PAD.top, y2: HEIGHT - PAD.bottom }));
  svg.append(svgEl('line', { class: 'axis', x1: PAD.left, x2: WIDTH - PAD.right, y1: HEIGHT - PAD.bottom, y2: HEIGHT - PAD.bottom }));
  svg.append(svgEl('text', { x: WIDTH - PAD.right, y: HEIGHT - 4, 'text-anchor': 'end' }, xLabel));
  let legendX = PAD.left;
  for (const s of series) {
    const points = s.points
      .filter(([, y]) => y !== null && Number.isFinite(y))
      .map(([x, y]) => `${px(x).toFixed(1)},${py(y).toFixed(1)}`)
      .join(' ');
    svg.append(svgEl('polyline', { points, stroke: s.color, 'data-series': s.name }));
    svg.append(svgEl('rect', { x: legendX, y: 8, width: 10, height: 10, fill: s.color }));
    svg.append(svgEl('text', { x: legendX + 14, y: 17 }, s.name));
    legendX += 24 + 7 * s.name.length;
  }
}
