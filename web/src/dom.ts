// Tiny DOM helpers: no framework, just elements.

type Child = Node | string | number | null | undefined | false;
type Attrs = Record<string, string | number | boolean | EventListener | null | undefined>;

// h('button', {onclick: f, 'aria-label': 'E-stop'}, 'E-stop'): an element with attributes
// (on* become listeners; false/null/undefined are left out) and children.
export function h<K extends keyof HTMLElementTagNameMap>(
  tag: K, attrs: Attrs = {}, ...children: Child[]): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === null || v === undefined || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') {
      el.addEventListener(k.slice(2), v);
    } else {
      el.setAttribute(k, v === true ? '' : String(v));
    }
  }
  append(el, ...children);
  return el;
}

export function append(el: Node, ...children: Child[]): void {
  for (const c of children) {
    if (c === null || c === undefined || c === false) continue;
    el.appendChild(typeof c === 'object' ? c : document.createTextNode(String(c)));
  }
}

// Replaces an element's children.
export function fill(el: Element, ...children: Child[]): void {
  el.replaceChildren();
  append(el, ...children);
}

// A table with a caption, a header row and one row per item.
export function table<T>(caption: string, columns: [string, (row: T) => Child][],
                         rows: T[], rowAttrs?: (row: T) => Attrs): HTMLTableElement {
  return h('table', {},
    h('caption', {}, caption),
    h('thead', {}, h('tr', {}, ...columns.map(([name]) => h('th', { scope: 'col' }, name)))),
    h('tbody', {}, ...rows.map((r) =>
      h('tr', rowAttrs ? rowAttrs(r) : {}, ...columns.map(([, cell]) => h('td', {}, cell(r)))))));
}

export function fmt(v: unknown, digits = 1): string {
  if (v === null || v === undefined) return '–';
  if (typeof v === 'number') return Number.isFinite(v) ? v.toFixed(digits) : '–';
  return String(v);
}

export function ago(unixS: number | null | undefined): string {
  if (unixS === null || unixS === undefined) return 'never';
  const s = Math.max(0, Date.now() / 1000 - unixS);
  return s < 90 ? `${s.toFixed(0)} s ago` : `${(s / 60).toFixed(0)} min ago`;
}

export function time(unixS: number | null | undefined): string {
  if (!unixS) return '–';
  return new Date(unixS * 1000).toLocaleString();
}
