// Starts the real server once for the whole run; its URL and data directory reach the tests
// through STUDIO_URL / STUDIO_TOKEN / E2E_DATA. Set STUDIO_URL (and STUDIO_TOKEN) yourself to test a server
// that is already running.
import fs from 'node:fs';
import { startServer } from './server.mjs';

export default async function globalSetup() {
  if (process.env.STUDIO_URL) return undefined;
  const server = await startServer({ workers: 1 });
  process.env.STUDIO_URL = server.url;
  process.env.STUDIO_TOKEN = server.token ?? '';
  process.env.E2E_DATA = server.data;
  console.log(`e2e: physmotion serve at ${server.url}, data ${server.data}`);
  return async () => {
    await server.stop();
    if (process.env.E2E_KEEP) console.log(`e2e: kept ${server.data}`);
    else fs.rmSync(server.data, { recursive: true, force: true });
  };
}
