// Pixel reading on the overlay canvas: where a landmark at video pixel (x, y) lands on the canvas
// (object-fit: contain letterboxing of the video, the same as the <video> element), and what the
// canvas holds around it.
import type { Page } from '@playwright/test';

export type Px = { x: number; y: number; r: number; g: number; b: number; a: number };

/** For each video-pixel point: the most opaque canvas pixel within `radius` canvas pixels. */
export async function overlayPixels(page: Page, imageSize: [number, number], points: [number, number][], radius = 2): Promise<Px[]> {
  return page.evaluate(({ W, H, pts, rad }) => {
    const c = document.querySelector('[data-testid=overlay]') as HTMLCanvasElement;
    const ctx = c.getContext('2d')!;
    const scale = Math.min(c.width / W, c.height / H);
    const ox = (c.width - W * scale) / 2, oy = (c.height - H * scale) / 2;
    return pts.map(([x, y]) => {
      const cx = Math.round(ox + x * scale), cy = Math.round(oy + y * scale);
      const d = ctx.getImageData(cx - rad, cy - rad, 2 * rad + 1, 2 * rad + 1).data;
      let best = { x: cx, y: cy, r: 0, g: 0, b: 0, a: 0 };
      for (let i = 0; i < d.length; i += 4) if (d[i + 3] > best.a) best = { x: cx, y: cy, r: d[i], g: d[i + 1], b: d[i + 2], a: d[i + 3] };
      return best;
    });
  }, { W: imageSize[0], H: imageSize[1], pts: points, rad: radius });
}

/** Count of non-transparent pixels on the whole overlay canvas. */
export async function overlayInk(page: Page): Promise<number> {
  return page.evaluate(() => {
    const c = document.querySelector('[data-testid=overlay]') as HTMLCanvasElement;
    const d = c.getContext('2d')!.getImageData(0, 0, c.width, c.height).data;
    let n = 0;
    for (let i = 3; i < d.length; i += 4) if (d[i] > 0) n++;
    return n;
  });
}
