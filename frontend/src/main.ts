// The studio: the start page at #/ and a project's workspace at #/p/<id> (hash routes, so the
// server serves one index.html at any base path).
import './styles.css';
import { startPage } from './start';
import { workspace } from './workspace';

const root = document.getElementById('app')!;
let close: (() => void) | null = null;
let seq = 0;

async function route() {
  const my = ++seq;
  close?.();
  close = null;
  const m = location.hash.match(/^#\/p\/([0-9a-f]{32})/);
  if (m) {
    const c = await workspace(root, m[1], () => { location.hash = '#/'; });
    if (my !== seq) c();
    else close = c;
  } else {
    close = startPage(root, (pid) => { location.hash = `#/p/${pid}`; });
  }
}

window.addEventListener('hashchange', route);
route();
