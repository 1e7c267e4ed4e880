// Server-Sent Events: a parser, a fetch-based transport (so that Last-Event-ID is ours to send),
// and a client that reconnects after a dropped connection and resumes after the last event it
// saw: no event is lost and none is delivered twice (ids only grow, see docs/user/service.md).

export interface SSEMessage { id: string | null; event: string; data: string }

/** Incremental SSE parser (WHATWG rules: \n, \r\n or \r line ends, comments, multi-line data). */
export class SSEParser {
  private buf = '';
  private data: string[] = [];
  private event = '';
  private id: string | null = null;
  private sawCR = false;
  retry: number | null = null;

  constructor(private readonly onMessage: (m: SSEMessage) => void) {}

  push(chunk: string): void {
    let s = chunk;
    if (this.sawCR && s.startsWith('\n')) s = s.slice(1);
    this.sawCR = false;
    this.buf += s;
    let start = 0;
    for (let i = 0; i < this.buf.length; i++) {
      const c = this.buf[i];
      if (c === '\n' || c === '\r') {
        this.line(this.buf.slice(start, i));
        if (c === '\r') {
          if (i + 1 < this.buf.length) { if (this.buf[i + 1] === '\n') i++; } else this.sawCR = true;
        }
        start = i + 1;
      }
    }
    this.buf = this.buf.slice(start);
  }

  private line(l: string): void {
    if (l === '') {
      if (this.data.length) this.onMessage({ id: this.id, event: this.event || 'message', data: this.data.join('\n') });
      this.data = [];
      this.event = '';
      this.id = null;
      return;
    }
    if (l.startsWith(':')) return;
    const k = l.indexOf(':');
    const field = k < 0 ? l : l.slice(0, k);
    let value = k < 0 ? '' : l.slice(k + 1);
    if (value.startsWith(' ')) value = value.slice(1);
    if (field === 'data') this.data.push(value);
    else if (field === 'event') this.event = value;
    else if (field === 'id') { if (!value.includes('\0')) this.id = value; }
    else if (field === 'retry' && /^\d+$/.test(value)) this.retry = Number(value);
  }
}

export interface TransportHandlers {
  onOpen(): void;
  onMessage(m: SSEMessage): void;
  /** the connection ended (error set when it failed; null when the server closed it) */
  onClose(error: Error | null): void;
  onRetry?(ms: number): void;
}
export interface TransportConnection { close(): void }
export type Transport = (url: string, lastEventId: string | null, h: TransportHandlers) => TransportConnection;

/** fetch + ReadableStream transport: sends Last-Event-ID as a header. */
export const fetchTransport: Transport = (url, lastEventId, h) => {
  const ctl = new AbortController();
  let closed = false;
  (async () => {
    try {
      const headers: Record<string, string> = { Accept: 'text/event-stream' };
      if (lastEventId) headers['Last-Event-ID'] = lastEventId;
      const resp = await fetch(url, { headers, signal: ctl.signal, cache: 'no-store' });
      if (!resp.ok || !resp.body) throw new Error(`event stream answered ${resp.status}`);
      h.onOpen();
      const parser = new SSEParser((m) => h.onMessage(m));
      const reader = resp.body.getReader();
      const dec = new TextDecoder();
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        parser.push(dec.decode(value, { stream: true }));
        if (parser.retry != null) { h.onRetry?.(parser.retry); parser.retry = null; }
      }
      if (!closed) h.onClose(null);
    } catch (e) {
      if (!closed) h.onClose(e instanceof Error ? e : new Error(String(e)));
    }
  })();
  return { close() { closed = true; ctl.abort(); } };
};

export type StreamStatus = 'connecting' | 'open' | 'reconnecting' | 'closed';

/** D: what the events' data are (JSON.parse'd, or the plain text of a non-JSON event; not checked) */
export interface StreamOptions<D = unknown> {
  transport?: Transport;
  /** id of the last event already handled (resume after it) */
  lastEventId?: number;
  onEvent(type: string, data: D, id: number): void;
  onStatus?(s: StreamStatus, error: Error | null): void;
  /** stop for good after this event (e.g. a job's final event) */
  isFinal?(type: string, data: D): boolean;
  /** reconnect delay in ms for attempt n (0-based) */
  backoff?(attempt: number, serverRetry: number | null): number;
  setTimeout?: (f: () => void, ms: number) => unknown;
  clearTimeout?: (h: unknown) => void;
}

export class StreamClient<D = unknown> {
  lastId: number;
  status: StreamStatus = 'closed';
  reconnects = 0;
  private conn: TransportConnection | null = null;
  private timer: unknown = null;
  private stopped = false;
  private attempt = 0;
  private serverRetry: number | null = null;
  private readonly transport: Transport;

  constructor(private readonly url: string, private readonly opts: StreamOptions<D>) {
    this.lastId = opts.lastEventId ?? 0;
    this.transport = opts.transport ?? fetchTransport;
  }

  start(): this {
    this.stopped = false;
    this.connect();
    return this;
  }

  stop(): void {
    this.stopped = true;
    if (this.timer != null) (this.opts.clearTimeout ?? clearTimeout)(this.timer as any);
    this.timer = null;
    this.conn?.close();
    this.conn = null;
    this.setStatus('closed', null);
  }

  /** Drop the connection as if the network failed (tests, and the "reconnect" button). */
  drop(): void {
    const c = this.conn;
    this.conn = null;
    c?.close();
    if (!this.stopped) this.scheduleReconnect(new Error('connection dropped'));
  }

  private setStatus(s: StreamStatus, e: Error | null) {
    this.status = s;
    this.opts.onStatus?.(s, e);
  }

  private connect() {
    this.setStatus(this.reconnects ? 'reconnecting' : 'connecting', null);
    const conn: TransportConnection = this.transport(this.url, this.lastId > 0 ? String(this.lastId) : null, {
      onOpen: () => { if (this.conn === conn) { this.attempt = 0; this.setStatus('open', null); } },
      onRetry: (ms) => { this.serverRetry = ms; },
      onMessage: (m) => {
        if (this.conn !== conn || this.stopped) return;
        const id = m.id != null && m.id !== '' ? Number(m.id) : NaN;
        if (Number.isFinite(id)) {
          if (id <= this.lastId) return; // already delivered: never twice
          this.lastId = id;
        }
        let data: unknown = m.data;
        try { data = JSON.parse(m.data); } catch { /* plain text event */ }
        this.opts.onEvent(m.event, data as D, id);
        if (this.opts.isFinal?.(m.event, data as D)) this.stop();
      },
      onClose: (err) => {
        if (this.conn !== conn) return;
        this.conn = null;
        if (!this.stopped) this.scheduleReconnect(err);
      },
    });
    this.conn = conn;
  }

  private scheduleReconnect(err: Error | null) {
    if (this.timer != null) return;
    this.setStatus('reconnecting', err);
    const ms = this.opts.backoff ? this.opts.backoff(this.attempt, this.serverRetry)
      : this.attempt === 0 ? 300 : Math.min(10000, (this.serverRetry ?? 1000) * Math.pow(1.5, this.attempt - 1));
    this.attempt++;
    this.timer = (this.opts.setTimeout ?? setTimeout)(() => {
      this.timer = null;
      if (this.stopped) return;
      this.reconnects++;
      this.connect();
    }, ms);
  }
}
