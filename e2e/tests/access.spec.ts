// Access in the browser: the server of these tests runs with a token (PHYSMOTION_TOKEN). Without
// it the studio answers 401; the printed link (/?token=...) sets the studio's cookie and opens the
// studio. A page of another origin (here another port of the same host: the same site, so the
// cookie goes along) cannot create a project or resume a job, by form, fetch or text/plain post.
import http from 'node:http';
import type { AddressInfo } from 'node:net';
import { api, tokenOf, waitJob } from '../server.mjs';
import { test, expect, URL_ } from './fixtures';

test('without the token the studio is a 401; the printed link sets the cookie and opens it', async ({ browser }) => {
  const token = tokenOf(URL_());
  test.skip(!token, 'the server runs without a token');
  const ctx = await browser.newContext(); // no cookie
  const page = await ctx.newPage();
  const denied = await page.goto(URL_() + '/');
  expect(denied?.status()).toBe(401);
  await expect(page.locator('body')).toContainText('token');
  const r = await page.goto(`${URL_()}/?token=${encodeURIComponent(token!)}`);
  expect(r?.status()).toBe(200);
  expect(new URL(page.url()).search).toBe(''); // the token leaves the address bar
  const cookie = (await ctx.cookies(URL_())).find((c) => c.name === 'physmotion_token');
  expect(cookie?.httpOnly).toBe(true);
  const list = await page.evaluate(async () => (await fetch('/api/projects')).status);
  expect(list).toBe(200);
  await ctx.close();
});

test('a page of another origin cannot create a project or resume a job', async ({ page }) => {
  const url = URL_();
  const before = (await api(url, 'GET', '/api/projects')).json.projects.length;
  const proj = (await api(url, 'POST', '/api/projects', { sample: 'pose2sim', name: 'e2e access' })).json;
  const job = (await api(url, 'POST', `/api/projects/${proj.id}/jobs`, { kind: 'detect' })).json;
  await api(url, 'POST', `/api/projects/${proj.id}/jobs/${job.id}/cancel`, {});
  expect((await waitJob(url, proj.id, job.id)).state).toBe('cancelled');
  const html = `<!doctype html><body>
    <form id="f" method="POST" action="${url}/api/projects" enctype="application/x-www-form-urlencoded">
      <input name="sample" value="pose2sim"></form>
    <script>
      window.attempts = Promise.allSettled([
        fetch('${url}/api/projects', { method: 'POST', mode: 'no-cors', credentials: 'include', body: (() => { const f = new FormData(); f.append('video', new Blob(['x']), 'a.mp4'); return f; })() }),
        fetch('${url}/api/projects/${proj.id}/jobs/${job.id}/resume', { method: 'POST', mode: 'no-cors', credentials: 'include', headers: { 'Content-Type': 'text/plain' }, body: '{}' }),
        fetch('${url}/api/projects', { method: 'POST', mode: 'no-cors', credentials: 'include', headers: { 'Content-Type': 'text/plain' }, body: '{"sample": "pose2sim"}' }),
      ]);
    </script></body>`;
  const attacker = http.createServer((_req, res) => { res.writeHead(200, { 'Content-Type': 'text/html' }); res.end(html); });
  await new Promise<void>((r) => attacker.listen(0, '127.0.0.1', r));
  try {
    await page.goto(`http://127.0.0.1:${(attacker.address() as AddressInfo).port}/`);
    await page.evaluate(() => (window as any).attempts);
    const nav = page.waitForNavigation();
    await page.evaluate(() => (document.getElementById('f') as HTMLFormElement).submit());
    await nav;
    await expect(page.locator('body')).toContainText('forbidden_origin'); // the form post's answer
  } finally {
    attacker.close();
  }
  expect((await api(url, 'GET', `/api/projects/${proj.id}/jobs/${job.id}`)).json.state).toBe('cancelled');
  expect((await api(url, 'GET', '/api/projects')).json.projects.length).toBe(before + 1);
  await api(url, 'DELETE', `/api/projects/${proj.id}`);
});
