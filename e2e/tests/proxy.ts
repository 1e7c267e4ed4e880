// A loopback HTTP proxy in front of the real server, so that a test can drop connections the way a
// flaky network does (the browser's offline emulation leaves an open stream on loopback alone).
import http from 'node:http';
import type { AddressInfo, Socket } from 'node:net';

export async function startProxy(target: string) {
  const t = new URL(target);
  const streams = new Set<Socket>();
  const server = http.createServer((req, res) => {
    const up = http.request({ host: t.hostname, port: t.port, method: req.method, path: req.url, headers: req.headers }, (r) => {
      res.writeHead(r.statusCode ?? 502, r.headers);
      r.pipe(res);
    });
    up.on('error', () => res.destroy());
    req.pipe(up);
    if (/\/events/.test(req.url ?? '')) {
      const s = req.socket;
      streams.add(s);
      s.on('close', () => streams.delete(s));
      res.on('close', () => up.destroy());
    }
  });
  await new Promise<void>((r) => server.listen(0, '127.0.0.1', r));
  const url = `http://127.0.0.1:${(server.address() as AddressInfo).port}`;
  return {
    url,
    /** cut every open event stream (the TCP connection, without a clean end) */
    dropStreams(): number { const n = streams.size; for (const s of streams) s.destroy(); return n; },
    close: () => new Promise<void>((r) => { server.closeAllConnections(); server.close(() => r()); }),
  };
}
