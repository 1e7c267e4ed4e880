import { describe, expect, it } from 'vitest';
import http from 'node:http';
import type { AddressInfo } from 'node:net';
import { SSEParser, StreamClient, type Transport, fetchTransport, type SSEMessage } from '../src/sse';

describe('SSEParser', () => {
  it('parses ids, events, multi-line data, comments and any line ending, across chunk splits', () => {
    const got: SSEMessage[] = [];
    const p = new SSEParser((m) => got.push(m));
    const text = 'retry: 2000\n\n: keepalive\n\nid: 1\nevent: progress\ndata: {"a":1}\n\nid: 2\r\nevent: window\r\ndata: x\r\ndata: y\r\n\r\nid: 3\revent: done\rdata: z\r\r';
    for (let i = 0; i < text.length; i += 3) p.push(text.slice(i, i + 3));
    expect(got).toEqual([
      { id: '1', event: 'progress', data: '{"a":1}' },
      { id: '2', event: 'window', data: 'x\ny' },
      { id: '3', event: 'done', data: 'z' },
    ]);
    expect(p.retry).toBe(2000);
  });
});

/** A fake server: an event log; each connection gets the events after Last-Event-ID, and the
 *  test can cut it after k events (a dropped connection). */
function fakeTransport(log: { id: number; type: string }[], cutAfter: number[]) {
  const seen: (string | null)[] = [];
  let conn = 0;
  const t: Transport = (_url, lastId, h) => {
    seen.push(lastId);
    const cut = cutAfter[conn++] ?? Infinity;
    let open = true;
    queueMicrotask(() => {
      h.onOpen();
      let sent = 0;
      for (const e of log) {
        if (!open) return;
        if (lastId && e.id <= Number(lastId)) continue;
        if (sent >= cut) { h.onClose(new Error('network down')); return; }
        h.onMessage({ id: String(e.id), event: e.type, data: JSON.stringify({ n: e.id }) });
        sent++;
      }
      // a replayed duplicate (a proxy re-sending the last event) must be ignored
      if (open && log.length) h.onMessage({ id: String(log[log.length - 1].id), event: 'dup', data: '{}' });
    });
    return { close() { open = false; } };
  };
  return { t, seen };
}

describe('StreamClient', () => {
  it('reconnects with Last-Event-ID after drops; no lost or duplicated events', async () => {
    const log = Array.from({ length: 20 }, (_, i) => ({ id: i + 1, type: i === 19 ? 'done' : 'progress' }));
    const { t, seen } = fakeTransport(log, [5, 3, 7]);
    const got: number[] = [];
    await new Promise<void>((resolve) => {
      new StreamClient<{ n: number }>('/x', {
        transport: t,
        backoff: () => 0,
        onEvent: (type, data, id) => { expect(type).not.toBe('dup'); got.push(id); expect(data.n).toBe(id); },
        isFinal: (type) => type === 'done',
        onStatus: (s) => { if (s === 'closed') resolve(); },
      }).start();
    });
    expect(got).toEqual(log.map((e) => e.id));
    expect(seen).toEqual([null, '5', '8', '15']);
  });

  it('resumes after a given id', async () => {
    const log = Array.from({ length: 6 }, (_, i) => ({ id: i + 1, type: i === 5 ? 'done' : 'progress' }));
    const { t, seen } = fakeTransport(log, []);
    const got: number[] = [];
    await new Promise<void>((resolve) => {
      new StreamClient('/x', { transport: t, lastEventId: 3, backoff: () => 0, onEvent: (_t, _d, id) => got.push(id),
        isFinal: (type) => type === 'done', onStatus: (s) => { if (s === 'closed') resolve(); } }).start();
    });
    expect(got).toEqual([4, 5, 6]);
    expect(seen).toEqual(['3']);
  });

  it('works over real HTTP with the fetch transport and a server that drops the connection', async () => {
    const N = 12;
    const headersSeen: (string | undefined)[] = [];
    let connections = 0;
    const server = http.createServer((req, res) => {
      const last = Number(req.headers['last-event-id'] ?? 0);
      headersSeen.push(req.headers['last-event-id'] as string | undefined);
      connections++;
      res.writeHead(200, { 'Content-Type': 'text/event-stream' });
      res.write('retry: 10\n\n');
      let i = last + 1;
      const perConn = connections === 1 ? 4 : 5;
      let sent = 0;
      const tick = () => {
        if (i > N) { res.end(); return; }
        if (sent === perConn) { res.destroy(); return; } // drop mid-stream
        res.write(`id: ${i}\nevent: ${i === N ? 'done' : 'progress'}\ndata: {"i":${i}}\n\n`);
        i++; sent++;
        setTimeout(tick, 1);
      };
      tick();
    });
    await new Promise<void>((r) => server.listen(0, '127.0.0.1', () => r()));
    const port = (server.address() as AddressInfo).port;
    const got: number[] = [];
    await new Promise<void>((resolve) => {
      new StreamClient<{ i: number }>(`http://127.0.0.1:${port}/events`, {
        transport: fetchTransport, backoff: () => 5,
        onEvent: (_t, d) => got.push(d.i), isFinal: (t) => t === 'done',
        onStatus: (s) => { if (s === 'closed') resolve(); },
      }).start();
    });
    server.close();
    expect(got).toEqual(Array.from({ length: N }, (_, k) => k + 1));
    expect(headersSeen).toEqual([undefined, '4', '9']);
  });
});
