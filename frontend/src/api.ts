// The service's HTTP API (docs/user/service.md): JSON calls with plain-word errors, XHR uploads with
// progress, and arrays as typed arrays from their .bin hrefs (little-endian float32).

export class ApiError extends Error {
  constructor(readonly status: number, readonly code: string, message: string, readonly field: string | null = null) {
    super(message);
  }
}

/** Prefix of the studio's base path (the server serves the studio at / and the API at /api). */
const basePath = (() => {
  if (typeof document === 'undefined') return '';
  const u = new URL('.', document.baseURI);
  return u.pathname.replace(/\/$/, '');
})();

/** Absolute URL for an API path ("/api/..." or "api/...") or an href the server returned. */
export function apiUrl(path: string): string {
  if (/^https?:/.test(path)) return path;
  const p = path.startsWith('/') ? path : `/${path}`;
  return basePath + p;
}

async function errorOf(resp: Response): Promise<ApiError> {
  let body: any = null;
  try { body = await resp.json(); } catch { /* not JSON */ }
  const e = body?.error;
  if (e) return new ApiError(resp.status, e.code ?? 'error', e.message ?? `request failed (${resp.status})`, e.field ?? null);
  return new ApiError(resp.status, 'http', `the server answered ${resp.status} ${resp.statusText}`.trim());
}

export interface JsonResult<T> { data: T; etag: string | null }

/** Sent with every call: the server refuses state-changing requests without it (or JSON), which no
 *  other web page can send here without a CORS preflight (docs/user/service.md, "Access"). */
export const CLIENT_HEADER = { 'X-Requested-With': 'physmotion-studio' };

export async function request<T = any>(method: string, path: string, body?: unknown,
  headers: Record<string, string> = {}): Promise<JsonResult<T>> {
  let resp: Response;
  try {
    resp = await fetch(apiUrl(path), {
      method,
      headers: body !== undefined ? { 'Content-Type': 'application/json', ...CLIENT_HEADER, ...headers } : { ...CLIENT_HEADER, ...headers },
      body: body !== undefined ? JSON.stringify(body) : undefined,
    });
  } catch {
    throw new ApiError(0, 'network', 'the server cannot be reached; check that `physmotion serve` is running');
  }
  if (!resp.ok) throw await errorOf(resp);
  const text = resp.status === 204 ? '' : await resp.text();
  return { data: (text ? JSON.parse(text) : null) as T, etag: resp.headers.get('ETag') };
}

export const getJson = <T = any>(path: string) => request<T>('GET', path).then((r) => r.data);
export const postJson = <T = any>(path: string, body?: unknown) => request<T>('POST', path, body ?? {}).then((r) => r.data);

export interface ArrayRef { dtype: string; shape: number[]; href: string }

/** A float32 array from its href; checks the byte count against the shape. */
export async function fetchArray(ref: ArrayRef | string, shape?: number[]): Promise<{ data: Float32Array; shape: number[] }> {
  const href = typeof ref === 'string' ? ref : ref.href;
  const resp = await fetch(apiUrl(href));
  if (!resp.ok) throw await errorOf(resp);
  const buf = await resp.arrayBuffer();
  const hdr = resp.headers.get('X-Array-Shape');
  const sh = hdr ? hdr.split(',').filter(Boolean).map(Number) : (typeof ref === 'string' ? shape ?? [] : ref.shape);
  const n = sh.reduce((a, b) => a * b, 1);
  if (buf.byteLength !== n * 4) throw new ApiError(0, 'bad_array', `array ${href} has ${buf.byteLength} bytes, expected ${n * 4} for shape ${sh}`);
  // little-endian float32 on the wire; every browser we support is little-endian, but check
  const le = new Uint8Array(new Uint16Array([1]).buffer)[0] === 1;
  let data: Float32Array;
  if (le) data = new Float32Array(buf);
  else {
    const dv = new DataView(buf);
    data = new Float32Array(n);
    for (let i = 0; i < n; i++) data[i] = dv.getFloat32(4 * i, true);
  }
  return { data, shape: sh };
}

/** multipart upload with progress (XHR: fetch has no upload progress). */
export function upload(path: string, field: string, file: File, onProgress: (fraction: number) => void): {
  promise: Promise<any>; abort(): void } {
  const xhr = new XMLHttpRequest();
  const promise = new Promise<any>((resolve, reject) => {
    xhr.open('POST', apiUrl(path));
    for (const [k, v] of Object.entries(CLIENT_HEADER)) xhr.setRequestHeader(k, v);
    xhr.responseType = 'text';
    xhr.upload.onprogress = (e) => { if (e.lengthComputable) onProgress(e.loaded / e.total); };
    xhr.onload = () => {
      let body: any = null;
      try { body = JSON.parse(xhr.responseText); } catch { /* not JSON */ }
      if (xhr.status >= 200 && xhr.status < 300) { onProgress(1); resolve(body); return; }
      const e = body?.error;
      reject(e ? new ApiError(xhr.status, e.code, e.message, e.field ?? null)
        : new ApiError(xhr.status, 'http', xhr.status === 413 ? 'the file is larger than the server accepts'
          : `the upload failed (${xhr.status})`));
    };
    xhr.onerror = () => reject(new ApiError(0, 'network', 'the upload was interrupted: the server cannot be reached'));
    xhr.onabort = () => reject(new ApiError(0, 'aborted', 'the upload was cancelled'));
    const fd = new FormData();
    fd.append(field, file, file.name);
    xhr.send(fd);
  });
  return { promise, abort: () => xhr.abort() };
}

/** Plain words for an error, with the field it names. */
export function errorText(e: unknown): string {
  if (e instanceof ApiError) return e.field ? `${e.message} (field: ${e.field})` : e.message;
  if (e instanceof Error) return e.message;
  return String(e);
}
