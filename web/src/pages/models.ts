// Models: the registry's models with their lineage, its aliases with a rollout slider
// (operators), and the evaluation reports (the paper's table) with their trajectory plots.
import { blobUrl, get, may, message, request } from '../api';
import { fill, fmt, h, table, time } from '../dom';

export function modelsPage(root: HTMLElement): () => void {
  const modelsEl = h('section', { 'aria-label': 'Models' }, h('h2', {}, 'Models'), h('p', {}, 'loading…'));
  const aliasesEl = h('section', { 'aria-label': 'Aliases' }, h('h2', {}, 'Aliases'));
  const evalEl = h('section', { 'aria-label': 'Evaluation' }, h('h2', {}, 'Evaluation'));
  const status = h('p', { role: 'status', class: 'status' });
  root.append(h('h1', {}, 'Models'), status, modelsEl, aliasesEl, evalEl);
  const urls: string[] = [];
  // A version's lineage from its manifest (GET models/{id}: manifest_json): the episodes it
  // was trained on, its label source and the relabeler's versions, the depth source.
  const lineage = (manifest: any) => {
    const l = manifest?.lineage ?? {};
    const eps = l.episodes ? `${l.episodes.train?.length ?? 0} train / ${l.episodes.validation?.length ?? 0} validation episodes` : null;
    const versions = l.label_versions && Object.keys(l.label_versions).length ? `relabeler: ${JSON.stringify(l.label_versions)}` : null;
    return [eps, l.labels && `labels: ${l.labels}`, versions, l.depth && `depth: ${l.depth}`].filter(Boolean).join('; ') || '–';
  };
  async function loadModels() {
    try {
      const r = await get('/api/v1/models');
      const models: any[] = r?.versions ?? [];
      const manifests = new Map<string, any>();
      await Promise.all(models.slice(0, 30).map(async (m) => {
        try { manifests.set(m.version, JSON.parse((await get(`/api/v1/models/${encodeURIComponent(m.version)}`)).manifest_json)); } catch { /* listed without */ }
      }));
      fill(modelsEl, h('h2', {}, 'Models'), table<any>(`${models.length} models`, [
        ['Version', (m) => m.version], ['Kind', (m) => `${m.kind} ${m.size ?? ''}`],
        ['Created', (m) => time(m.created_unix_s)], ['Size', (m) => `${fmt((m.size_bytes ?? 0) / 1e6)} MB`],
        ['Lineage', (m) => lineage(manifests.get(m.version))],
      ], models));
    } catch (e) { fill(modelsEl, h('h2', {}, 'Models'), h('p', {}, `Models: ${message(e)}`)); }
  }
  async function loadAliases() {
    try {
      const r = await get('/api/v1/aliases');
      const aliases: any[] = Array.isArray(r) ? r : r.aliases ?? Object.entries(r).map(([name, v]: any) => ({ name, ...v }));
      fill(aliasesEl, h('h2', {}, 'Aliases'), table<any>(`${aliases.length} aliases`, [
        ['Alias', (a) => a.name ?? a.alias], ['Version', (a) => a.version ?? '–'],
        ['Rollout', (a) => rollout(a)],
      ], aliases));
    } catch (e) { fill(aliasesEl, h('h2', {}, 'Aliases'), h('p', {}, `Aliases: ${message(e)}`)); }
  }
  function rollout(a: any) {
    const name = a.name ?? a.alias;
    const pct = a.rollout_percent ?? a.percent ?? 100;
    if (!may('operator')) return `${fmt(pct, 0)} %`;
    const out = h('output', {}, `${fmt(pct, 0)} %`);
    const slider = h('input', { type: 'range', min: 0, max: 100, step: 5, value: pct, 'aria-label': `Rollout of ${name} (%)`,
      oninput: () => { out.textContent = `${slider.value} %`; } });
    const save = h('button', { type: 'button', 'aria-label': `Save rollout of ${name}`, onclick: async () => {
      try {
        await request('PUT', `/api/v1/aliases/${encodeURIComponent(name)}`, { version: a.version, rollout_percent: Number(slider.value) });
        status.textContent = `${name}: ${a.version} at ${slider.value} %`;
        loadAliases();
      } catch (e) { status.textContent = `Rollout of ${name}: ${message(e)}`; }
    } }, 'Save');
    return h('span', {}, slider, out, save);
  }
  async function loadEval() {
    try {
      const r = await get('/api/v1/eval');
      const runs: any[] = Array.isArray(r) ? r : r.runs ?? [];
      fill(evalEl, h('h2', {}, 'Evaluation'), runs.length ? '' : h('p', {}, 'No evaluation runs yet (fleetctl eval).'));
      for (const run of runs) {
        const id = typeof run === 'string' ? run : run.run;
        const rep = await get(`/api/v1/eval/${encodeURIComponent(id)}`);
        // The paper's table: one row per policy (goal success, coverage, time to goal, …).
        const rows: any[] = Object.entries(rep.report?.policies ?? {}).map(([policy, v]: any) => ({ policy, ...v }));
        const cols = rows.length ? Object.keys(rows[0]).filter((c) => typeof rows[0][c] !== 'object') : [];
        const section = h('section', { 'aria-label': `Evaluation ${id}` }, h('h3', {}, `Run ${id}`),
          rows.length ? table<any>(`Results of ${id}`, cols.map((c) => [c, (row: any) =>
            typeof row[c] === 'number' ? fmt(row[c], 3) : String(row[c] ?? '')] as [string, (r: any) => string]), rows)
            : h('p', {}, rep.report?.error ?? rep.error ?? 'no policies in this report'));
        const plots = h('div', { class: 'plots' });
        section.append(plots);
        evalEl.append(section);
        for (const file of rep.plots ?? []) {
          try {
            const url = await blobUrl(`/api/v1/eval/${encodeURIComponent(id)}/plots/${encodeURIComponent(file)}`);
            urls.push(url);
            plots.append(h('figure', {}, h('img', { src: url, alt: `${id} ${file}`, class: 'plot' }), h('figcaption', {}, file)));
          } catch { /* a missing plot is left out */ }
        }
      }
    } catch (e) { fill(evalEl, h('h2', {}, 'Evaluation'), h('p', {}, `Evaluation: ${message(e)}`)); }
  }
  loadModels(); loadAliases(); loadEval();
  return () => urls.forEach((u) => URL.revokeObjectURL(u));
}
