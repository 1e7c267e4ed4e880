import { afterEach, describe, expect, it, vi } from 'vitest';
import { request } from '../src/api';

// The server refuses state-changing requests that are neither JSON nor carry X-Requested-With
// (no other web page can send that header here without a CORS preflight).
describe('request', () => {
  afterEach(() => { vi.unstubAllGlobals(); });

  it('sends X-Requested-With with and without a body', async () => {
    const calls: RequestInit[] = [];
    vi.stubGlobal('fetch', async (_url: string, init: RequestInit) => { calls.push(init); return new Response(null, { status: 204 }); });
    await request('DELETE', '/api/projects/abc');
    await request('POST', '/api/projects', { sample: 'pose2sim' });
    for (const init of calls) expect((init.headers as Record<string, string>)['X-Requested-With']).toBe('physmotion-studio');
    expect((calls[1].headers as Record<string, string>)['Content-Type']).toBe('application/json');
  });
});
