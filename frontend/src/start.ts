// Start page: the projects, a drop zone and file picker (video or detections JSON), the built-in
// sample one click away, upload progress.
import { h, errorBox } from './dom';
import { getJson, postJson, upload, errorText, request } from './api';

export function startPage(root: HTMLElement, open: (pid: string) => void): () => void {
  const err = errorBox();
  const bar = h('div', { class: 'progress-fill' });
  const progressLabel = h('span', { class: 'progress-label' }, '');
  const progress = h('div', { class: 'progress', role: 'progressbar', testid: 'upload-progress', 'aria-valuemin': '0',
    'aria-valuemax': '100', 'aria-valuenow': '0', hidden: true }, bar, progressLabel);
  const input = h('input', { type: 'file', testid: 'file-input', accept: 'video/*,.mp4,.mov,.mkv,.webm,.avi,.json,application/json',
    class: 'visually-hidden', id: 'file-input' }) as HTMLInputElement;
  const drop = h('div', { class: 'drop-zone', testid: 'drop-zone', tabindex: '0', role: 'button',
    'aria-label': 'Drop a video or a detections file, or click to choose one' },
  h('div', { class: 'drop-title' }, 'Drop a video here'),
  h('div', { class: 'drop-sub' }, 'or a detections file (physmotion.detections/1 JSON) · ',
    h('label', { for: 'file-input', class: 'link' }, 'choose a file')),
  input);
  const sample = h('button', { class: 'primary', testid: 'sample-button' }, 'Open the built-in sample');
  const list = h('ul', { class: 'project-list', testid: 'project-list' });
  let busy = false;

  function setProgress(frac: number | null, label = '') {
    progress.hidden = frac == null;
    const pct = Math.round((frac ?? 0) * 100);
    progress.setAttribute('aria-valuenow', String(pct));
    bar.style.width = `${pct}%`;
    progressLabel.textContent = label || `${pct} %`;
  }

  async function send(file: File) {
    if (busy) return;
    err.show(null);
    const isJson = /\.json$/i.test(file.name) || file.type === 'application/json';
    busy = true;
    setProgress(0, `uploading ${file.name}…`);
    try {
      const p = await upload('/api/projects', isJson ? 'detections' : 'video', file, (f) => setProgress(f, `uploading ${file.name} · ${Math.round(f * 100)} %`)).promise;
      setProgress(1, 'uploaded');
      open(p.id);
    } catch (e) {
      setProgress(null);
      err.show(`${file.name}: ${errorText(e)}`);
    } finally {
      busy = false;
      input.value = '';
    }
  }

  input.addEventListener('change', () => { if (input.files?.[0]) send(input.files[0]); });
  drop.addEventListener('click', (e) => { if (e.target === drop || (e.target as HTMLElement).closest('.drop-title')) input.click(); });
  drop.addEventListener('keydown', (e) => { if (e.key === 'Enter' || e.key === ' ') { e.preventDefault(); input.click(); } });
  drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    const f = e.dataTransfer?.files?.[0];
    if (f) send(f);
  });
  sample.addEventListener('click', async () => {
    if (busy) return;
    busy = true;
    err.show(null);
    setProgress(0.5, 'creating the sample project…');
    try {
      const p = await postJson('/api/projects', { sample: 'pose2sim' });
      setProgress(1, 'ready');
      open(p.id);
    } catch (e) {
      setProgress(null);
      err.show(`the sample: ${errorText(e)}`);
    } finally { busy = false; }
  });

  async function refresh() {
    try {
      const { projects } = await getJson<{ projects: any[] }>('/api/projects');
      list.replaceChildren(...(projects.length ? projects.slice().reverse().map(item)
        : [h('li', { class: 'empty' }, 'No projects yet: drop a video or open the sample.')]));
    } catch (e) {
      list.replaceChildren(h('li', { class: 'empty' }, `The projects cannot be listed: ${errorText(e)}`));
    }
  }

  function item(p: any): HTMLElement {
    const v = p.video;
    const meta = v ? `${v.width}×${v.height} · ${v.frame_count} frames · ${Number(v.fps).toFixed(2)} fps` : 'detections file';
    const state = p.physics_job ? 'physics' : p.has_kinematic ? 'kinematic' : p.has_detections ? 'detected' : 'new';
    const del = h('button', { class: 'ghost small', title: 'Delete this project', 'aria-label': `Delete ${p.name}` }, 'Delete');
    const li = h('li', { class: 'project-item', testid: 'project-item', 'data-project-id': p.id, tabindex: '0' },
      h('div', { class: 'pi-name' }, p.name),
      h('div', { class: 'pi-meta' }, meta),
      h('span', { class: `badge ${state}` }, state),
      h('div', { class: 'pi-date' }, new Date(typeof p.created === 'number' ? p.created * 1000 : p.created).toLocaleString()),
      del);
    li.addEventListener('click', (e) => { if (e.target !== del) open(p.id); });
    li.addEventListener('keydown', (e) => { if (e.key === 'Enter') open(p.id); });
    const rowErr = errorBox();
    li.append(rowErr.el);
    del.addEventListener('click', async () => {
      if (!confirm(`Delete the project “${p.name}” and its files?`)) return;
      try { await request('DELETE', `/api/projects/${p.id}`); refresh(); } catch (e) { rowErr.show(errorText(e)); }
    });
    return li;
  }

  const page = h('div', { class: 'start-page', testid: 'start-page' },
    h('header', { class: 'start-head' }, h('h1', {}, 'physmotion', h('span', { class: 'dim' }, ' studio')),
      h('p', { class: 'dim' }, 'Physically plausible 3d motion from one video.')),
    h('section', { class: 'start-new' }, drop, h('div', { class: 'start-row' }, sample, progress), err.el),
    h('section', { class: 'start-projects' }, h('h2', {}, 'Projects'), list));
  root.replaceChildren(page);
  refresh();
  return () => { page.remove(); };
}
