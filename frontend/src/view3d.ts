// 3d panel (three.js): ground grid, obstacles, the physics body as capsules from the body
// description, the kinematic pose as a translucent ghost, contacts with force arrows, the COM
// trail, the camera frustum; orbit controls and a view through the video's camera.
// Per frame only matrices and buffer contents change: no allocation while scrubbing.
import * as THREE from 'three';
import { OrbitControls } from 'three/examples/jsm/controls/OrbitControls.js';
import { TransformControls } from 'three/examples/jsm/controls/TransformControls.js';
import { h } from './dom';
import type { BodyDescription, Studio } from './state';
import type { TrackData } from './tracks';
import { resultEdges } from './skeleton';
import { linkFrames, type FkLink } from './fk';

const TRAIL = 120;
const MAX_CONTACTS = 32;
const UP = new THREE.Vector3(0, 1, 0);

class BodyRig {
  readonly root = new THREE.Group();
  private links: THREE.Group[] = [];
  private fk: FkLink[] = [];
  private pos: Float64Array;
  private quat: Float64Array;
  private tmp = new Float64Array(4);
  private p = new THREE.Vector3();
  private q = new THREE.Quaternion();
  private one = new THREE.Vector3(1, 1, 1);
  private geoms: THREE.BufferGeometry[] = [];

  constructor(body: BodyDescription, material: THREE.Material) {
    const index = new Map(body.links.map((l, i) => [l.name, i]));
    body.links.forEach((l) => {
      const g = new THREE.Group();
      g.matrixAutoUpdate = false;
      for (const c of l.capsules) {
        const a = new THREE.Vector3(...(c.from as [number, number, number]));
        const b = new THREE.Vector3(...(c.to as [number, number, number]));
        const len = a.distanceTo(b);
        const geo = new THREE.CapsuleGeometry(c.radius, Math.max(len, 1e-4), 4, 10);
        this.geoms.push(geo);
        const m = new THREE.Mesh(geo, material);
        m.position.copy(a).add(b).multiplyScalar(0.5);
        if (len > 1e-6) m.quaternion.setFromUnitVectors(UP, b.clone().sub(a).normalize());
        m.updateMatrix();
        m.matrixAutoUpdate = false;
        g.add(m);
      }
      this.links.push(g);
      this.fk.push({ parent: l.parent == null ? -1 : index.get(l.parent) ?? -1, offset: l.offset as [number, number, number] });
      this.root.add(g);
    });
    this.pos = new Float64Array(this.links.length * 3);
    this.quat = new Float64Array(this.links.length * 4);
  }

  /** Forward kinematics of frame f (fk.ts, the same as skeleton.fk in the back end). */
  pose(t: TrackData, f: number): boolean {
    if (!t.hasPose || !t.have[f] || !linkFrames(this.fk, f, t.rootPos, t.rootQuat, t.jointQuat, t.Q, this.pos, this.quat, this.tmp)) {
      this.root.visible = false;
      return false;
    }
    this.root.visible = true;
    for (let i = 0; i < this.links.length; i++) {
      this.p.set(this.pos[3 * i], this.pos[3 * i + 1], this.pos[3 * i + 2]);
      this.q.set(this.quat[4 * i], this.quat[4 * i + 1], this.quat[4 * i + 2], this.quat[4 * i + 3]);
      this.links[i].matrix.compose(this.p, this.q, this.one);
      this.links[i].matrixWorldNeedsUpdate = true;
    }
    return true;
  }

  dispose() { this.geoms.forEach((g) => g.dispose()); this.root.removeFromParent(); }
}

/** Joint spheres and bone lines of a track (shown when a track has no link poses). */
class Stick {
  readonly root = new THREE.Group();
  private lines: THREE.LineSegments;
  private pos: Float32Array;
  constructor(private J: number, private edges: [number, number][], color: number, opacity: number) {
    this.pos = new Float32Array(edges.length * 6);
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(this.pos, 3).setUsage(THREE.DynamicDrawUsage));
    this.lines = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color, transparent: true, opacity }));
    this.lines.frustumCulled = false;
    this.root.add(this.lines);
  }
  pose(t: TrackData, f: number): boolean {
    if (!t.have[f] || t.J !== this.J) { this.root.visible = false; return false; }
    this.root.visible = true;
    const o = f * t.J * 3;
    let k = 0;
    for (const [a, b] of this.edges) {
      for (const j of [a, b]) {
        this.pos[k++] = t.jointsWorld[o + 3 * j];
        this.pos[k++] = t.jointsWorld[o + 3 * j + 1];
        this.pos[k++] = t.jointsWorld[o + 3 * j + 2];
      }
    }
    (this.lines.geometry.attributes.position as THREE.BufferAttribute).needsUpdate = true;
    return true;
  }
  dispose() { this.lines.geometry.dispose(); (this.lines.material as THREE.Material).dispose(); }
}

export class View3D {
  readonly el: HTMLElement;
  readonly canvas: HTMLCanvasElement;
  readonly renderer: THREE.WebGLRenderer;
  readonly scene = new THREE.Scene();
  readonly camera = new THREE.PerspectiveCamera(45, 1, 0.05, 200);
  readonly orbit: OrbitControls;
  readonly gizmo: TransformControls;
  readonly ground = new THREE.Group();
  readonly obstacles = new THREE.Group();
  private groundPlane: THREE.Mesh;
  private physRig: BodyRig | null = null;
  private kinRig: BodyRig | null = null;
  private physStick: Stick | null = null;
  private kinStick: Stick | null = null;
  private physMat = new THREE.MeshStandardMaterial({ color: 0x4fc98e, roughness: 0.55, metalness: 0.05 });
  private kinMat = new THREE.MeshStandardMaterial({ color: 0x8c9eff, transparent: true, opacity: 0.28, depthWrite: false, roughness: 0.8 });
  private boxGeo = new THREE.BoxGeometry(1, 1, 1);
  private boxMat = new THREE.MeshStandardMaterial({ color: 0x9a8f7a, roughness: 0.9, transparent: true, opacity: 0.85 });
  private boxSelMat = new THREE.MeshStandardMaterial({ color: 0xe0b060, roughness: 0.9, transparent: true, opacity: 0.9 });
  private contactDots: THREE.InstancedMesh;
  private arrows: THREE.ArrowHelper[] = [];
  private trail: THREE.Line;
  private trailPos = new Float32Array(TRAIL * 3);
  private frustum: THREE.LineSegments | null = null;
  private mode: 'orbit' | 'camera' = 'orbit';
  private dirty = true;
  private raf = 0;
  private last = 0;
  private ro: ResizeObserver;
  private off: (() => void)[] = [];
  private m4 = new THREE.Matrix4();
  private v3 = new THREE.Vector3();
  private v3b = new THREE.Vector3();
  private framed = false;
  /** the simulated floor's normal (scene tilt), the direction of ground contact forces */
  private groundUp = new THREE.Vector3(0, 1, 0);
  private viewBtns: Record<string, HTMLButtonElement> = {};
  /** joint world positions drawn now, by track (for the test hook) */
  drawn: { physics: TrackData | null; kinematic: TrackData | null; frame: number } = { physics: null, kinematic: null, frame: -1 };
  onGizmoChange: ((target: 'ground' | number, obj: THREE.Object3D, done: boolean) => void) | null = null;
  private gizmoTarget: 'ground' | number | null = null;
  private selected = -1;
  readonly software: boolean;
  /** the video frame behind the scene in the camera view */
  private bg: HTMLCanvasElement;
  private bgSource: HTMLVideoElement | null = null;
  private background = new THREE.Color(0x15171c);

  constructor(private s: Studio) {
    this.canvas = h('canvas', { testid: 'view3d', class: 'view3d' }) as HTMLCanvasElement;
    this.bg = h('canvas', { class: 'view3d-bg', hidden: true, 'aria-hidden': 'true' }) as HTMLCanvasElement;
    const btn = (id: string, label: string, title: string) => {
      const b = h('button', { testid: `view-${id}`, class: 'chip', title, onclick: () => this.setView(id as any) }, label) as HTMLButtonElement;
      this.viewBtns[id] = b;
      return b;
    };
    this.el = h('div', { class: 'panel view3d-panel' }, this.bg, this.canvas,
      h('div', { class: 'view-bar' }, btn('orbit', 'Orbit', 'Free orbit (drag to rotate, wheel to zoom)'),
        btn('camera', 'Through the camera', 'Look through the video camera (lines up with the video)')),
      h('div', { class: 'view-legend dim' }, h('span', { class: 'swatch', style: { background: '#4fc98e' } }), 'physics ',
        h('span', { class: 'swatch ghost', style: { background: '#8c9eff' } }), 'kinematic ',
        h('span', { class: 'swatch', style: { background: '#ff7a59' } }), 'contacts ',
        h('span', { class: 'swatch', style: { background: '#f2c14e' } }), 'COM'));
    // software WebGL (SwiftShader: headless, no GPU) pays dearly for MSAA: no antialiasing there
    this.software = isSoftwareGL();
    this.renderer = new THREE.WebGLRenderer({ canvas: this.canvas, antialias: !this.software, alpha: true, powerPreference: 'high-performance' });
    this.renderer.setPixelRatio(Math.min(2, window.devicePixelRatio || 1));
    this.scene.background = this.background;
    this.scene.add(new THREE.HemisphereLight(0xdfe6ff, 0x30302a, 1.6));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, 6, -4);
    this.scene.add(sun);

    const grid = new THREE.GridHelper(20, 40, 0x3a4050, 0x262a33);
    (grid.material as THREE.Material).transparent = true;
    (grid.material as THREE.Material).opacity = 0.9;
    this.groundPlane = new THREE.Mesh(new THREE.PlaneGeometry(20, 20).rotateX(-Math.PI / 2),
      new THREE.MeshBasicMaterial({ color: 0x1a1d23, polygonOffset: true, polygonOffsetFactor: 1, polygonOffsetUnits: 1 }));
    this.groundPlane.position.y = -0.001;
    this.ground.add(this.groundPlane, grid);
    this.ground.rotation.order = 'ZYX';
    this.scene.add(this.ground, this.obstacles);

    this.contactDots = new THREE.InstancedMesh(new THREE.SphereGeometry(0.025, 10, 8),
      new THREE.MeshBasicMaterial({ color: 0xff7a59, depthTest: false, transparent: true }), MAX_CONTACTS);
    this.contactDots.renderOrder = 5;
    this.contactDots.count = 0;
    this.contactDots.frustumCulled = false;
    this.scene.add(this.contactDots);
    for (let i = 0; i < MAX_CONTACTS; i++) {
      const a = new THREE.ArrowHelper(UP, new THREE.Vector3(), 0.3, 0xff7a59, 0.06, 0.035);
      a.visible = false;
      a.renderOrder = 5; // drawn over the body: contacts are under the feet
      a.traverse((o: any) => { if (o.material) { o.material.depthTest = false; o.material.transparent = true; } });
      this.arrows.push(a);
      this.scene.add(a);
    }
    const tg = new THREE.BufferGeometry();
    tg.setAttribute('position', new THREE.BufferAttribute(this.trailPos, 3).setUsage(THREE.DynamicDrawUsage));
    this.trail = new THREE.Line(tg, new THREE.LineBasicMaterial({ color: 0xf2c14e, transparent: true, opacity: 0.85 }));
    this.trail.frustumCulled = false;
    this.scene.add(this.trail);

    this.camera.position.set(2.5, 1.8, -3.5);
    this.orbit = new OrbitControls(this.camera, this.canvas);
    this.orbit.target.set(0, 0.9, 0);
    this.orbit.enableDamping = false;
    this.orbit.addEventListener('change', () => { this.dirty = true; });
    this.gizmo = new TransformControls(this.camera, this.canvas);
    this.gizmo.setSize(0.8);
    this.gizmo.addEventListener('dragging-changed', (e: any) => {
      this.orbit.enabled = !e.value && this.mode === 'orbit';
      if (!e.value && this.gizmoTarget != null && this.gizmo.object) this.onGizmoChange?.(this.gizmoTarget, this.gizmo.object, true);
    });
    this.gizmo.addEventListener('objectChange', () => {
      if (this.gizmoTarget != null && this.gizmo.object) this.onGizmoChange?.(this.gizmoTarget, this.gizmo.object, false);
      this.dirty = true;
    });
    this.gizmo.addEventListener('change', () => { this.dirty = true; });
    this.scene.add(this.gizmo.getHelper());

    this.ro = new ResizeObserver(() => this.resize());
    this.ro.observe(this.el);
    const mark = () => { this.dirty = true; };
    this.off.push(s.on('frame', mark), s.on('tracks', () => { this.ensureSticks(); this.frame(); mark(); }),
      s.on('body', () => { this.buildBody(); mark(); }), s.on('scene', () => { this.applyScene(); mark(); }),
      s.on('result', () => { this.buildFrustum(); this.frame(); mark(); }), s.on('toggles', mark));
    this.setView('orbit');
    this.applyScene();
    this.buildBody();
    this.buildFrustum();
    this.loop = this.loop.bind(this);
    this.raf = requestAnimationFrame(this.loop);
  }

  private resize() {
    const r = this.el.getBoundingClientRect();
    const w = Math.max(1, Math.floor(r.width)), hh = Math.max(1, Math.floor(r.height));
    this.renderer.setSize(w, hh, false);
    this.canvas.style.width = `${w}px`;
    this.canvas.style.height = `${hh}px`;
    this.camera.aspect = w / hh;
    if (this.mode === 'camera') { this.applyCameraView(); this.drawBackground(); }
    this.camera.updateProjectionMatrix();
    this.dirty = true;
  }

  private loop(now: number) {
    this.raf = requestAnimationFrame(this.loop);
    if (this.last) {
      const ft = this.s.frameTimes;
      ft.push(now - this.last);
      if (ft.length > 300) ft.splice(0, ft.length - 300);
    }
    this.last = now;
    if (!this.dirty && this.s.rendered3dFrame === this.s.frame) return;
    this.dirty = false;
    this.update(this.s.frame);
    this.clipToVideo();
    this.renderer.render(this.scene, this.camera);
    this.s.rendered3dFrame = this.s.frame;
  }

  private update(f: number) {
    const s = this.s;
    const phys = s.physicsTrack() ?? null;
    const kin = s.tracks.kinematic ?? null;
    let pOk = false, kOk = false;
    if (phys && this.physRig) pOk = this.physRig.pose(phys, f); else if (this.physRig) this.physRig.root.visible = false;
    if (kin && this.kinRig) kOk = this.kinRig.pose(kin, f); else if (this.kinRig) this.kinRig.root.visible = false;
    if (this.physStick) { if (phys && !pOk) this.physStick.pose(phys, f); else this.physStick.root.visible = false; }
    if (this.kinStick) { if (kin && !kOk) this.kinStick.pose(kin, f); else this.kinStick.root.visible = false; }
    if (this.physRig) this.physRig.root.visible = this.physRig.root.visible && s.toggles.physics;
    if (this.kinRig) this.kinRig.root.visible = this.kinRig.root.visible && s.toggles.kinematic;
    if (this.physStick) this.physStick.root.visible = this.physStick.root.visible && s.toggles.physics;
    if (this.kinStick) this.kinStick.root.visible = this.kinStick.root.visible && s.toggles.kinematic;
    this.drawn.physics = phys && phys.have[f] ? phys : null;
    this.drawn.kinematic = kin && kin.have[f] ? kin : null;
    this.drawn.frame = f;
    this.updateContacts(phys, f);
    this.updateTrail(phys && phys.have[f] && hasCom(phys, f) ? phys : kin, f);
  }

  private updateContacts(t: TrackData | null, f: number) {
    const cs = t?.contacts[f];
    const n = cs ? Math.min(cs.length, MAX_CONTACTS) : 0;
    const weight = (this.s.body?.mass_kg ?? 70) * 9.81;
    for (let i = 0; i < MAX_CONTACTS; i++) {
      const a = this.arrows[i];
      if (i >= n || !this.s.toggles.physics) { a.visible = false; continue; }
      const c = cs![i];
      this.m4.makeTranslation(c.point[0], c.point[1], c.point[2]);
      this.contactDots.setMatrixAt(i, this.m4);
      a.position.set(c.point[0], c.point[1], c.point[2]);
      a.setDirection(c.other === 'ground' || c.other == null ? this.groundUp : UP);
      a.setLength(Math.max(0.05, Math.min(1.2, (c.normal_force / weight) * 0.8)), 0.05, 0.03);
      a.visible = true;
    }
    this.contactDots.count = this.s.toggles.physics ? n : 0;
    this.contactDots.instanceMatrix.needsUpdate = true;
  }

  private updateTrail(t: TrackData | null, f: number) {
    if (!t) { this.trail.visible = false; return; }
    let k = 0;
    const from = Math.max(0, f - TRAIL + 1);
    for (let i = from; i <= f; i++) {
      if (!t.have[i]) continue;
      this.trailPos[k++] = t.com[i * 3]; this.trailPos[k++] = t.com[i * 3 + 1]; this.trailPos[k++] = t.com[i * 3 + 2];
    }
    this.trail.geometry.setDrawRange(0, k / 3);
    (this.trail.geometry.attributes.position as THREE.BufferAttribute).needsUpdate = true;
    this.trail.visible = k > 3;
  }

  private buildBody() {
    this.physRig?.dispose();
    this.kinRig?.dispose();
    this.physRig = this.kinRig = null;
    if (this.s.body) {
      this.physRig = new BodyRig(this.s.body, this.physMat);
      this.kinRig = new BodyRig(this.s.body, this.kinMat);
      this.kinRig.root.renderOrder = 2;
      this.scene.add(this.physRig.root, this.kinRig.root);
    }
    this.ensureSticks();
  }

  private ensureSticks() {
    const J = this.s.jointNames.length || 20;
    if (this.physStick) return;
    const edges = resultEdges(this.s.jointNames.length ? this.s.jointNames : undefined);
    this.physStick = new Stick(J, edges, 0x5ee0a0, 1);
    this.kinStick = new Stick(J, edges, 0x8c9eff, 0.6);
    this.scene.add(this.physStick.root, this.kinStick.root);
  }

  /** Centre the orbit on the person once data arrives. */
  private frame() {
    if (this.framed) return;
    const t = this.s.tracks.kinematic ?? this.s.physicsTrack();
    if (!t || !t.count) return;
    let f = this.s.frame;
    if (!t.have[f]) f = t.have.indexOf(1);
    const o = f * t.J * 3;
    this.orbit.target.set(t.jointsWorld[o], Math.max(0.8, t.jointsWorld[o + 1]), t.jointsWorld[o + 2]);
    if (this.s.T_world_cam) {
      const T = this.s.T_world_cam;
      // behind and above the real camera, a little to the side
      this.v3.set(T[0][3], T[1][3], T[2][3]);
      this.v3b.copy(this.orbit.target).sub(this.v3).setY(0).normalize();
      this.camera.position.copy(this.orbit.target).addScaledVector(this.v3b, -3.2).add(new THREE.Vector3(this.v3b.z * 1.8, 1.4, -this.v3b.x * 1.8));
    } else this.camera.position.copy(this.orbit.target).add(new THREE.Vector3(2.2, 1.2, -3));
    this.orbit.update();
    this.framed = true;
  }

  private buildFrustum() {
    const s = this.s;
    if (this.frustum) { this.frustum.geometry.dispose(); (this.frustum.material as THREE.Material).dispose(); this.frustum.removeFromParent(); this.frustum = null; }
    if (!s.T_world_cam || !s.camera || !s.imageSize[0]) return;
    const [W, H] = s.imageSize, c = s.camera, d = 0.5;
    const corners = [[0, 0], [W, 0], [W, H], [0, H]].map(([u, v]) => [((u - c.cx) / c.fx) * d, ((v - c.cy) / c.fy) * d, d]);
    const pts: number[] = [];
    const T = s.T_world_cam;
    const w = (p: number[]) => [0, 1, 2].map((i) => T[i][0] * p[0] + T[i][1] * p[1] + T[i][2] * p[2] + T[i][3]);
    const o = w([0, 0, 0]);
    const cw = corners.map(w);
    for (let i = 0; i < 4; i++) pts.push(...o, ...cw[i], ...cw[i], ...cw[(i + 1) % 4]);
    // a tick on the image's "up" edge
    const top = w([0, ((0 - c.cy) / c.fy) * d * 1.25, d]);
    pts.push(...cw[0], ...top, ...top, ...cw[1]);
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(pts, 3));
    this.frustum = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: 0xc8cdd8, transparent: true, opacity: 0.7 }));
    this.scene.add(this.frustum);
    if (this.mode === 'camera') this.applyCameraView();
  }

  setView(mode: 'orbit' | 'camera') {
    if (mode === 'camera' && !this.s.T_world_cam) mode = 'orbit';
    if (mode === 'camera' && this.mode === 'orbit') this.saved = { pos: this.camera.position.clone(), target: this.orbit.target.clone() };
    if (mode === 'orbit' && this.mode === 'camera' && this.saved) { this.camera.position.copy(this.saved.pos); this.orbit.target.copy(this.saved.target); }
    this.mode = mode;
    this.viewBtns.orbit?.classList.toggle('on', mode === 'orbit');
    this.viewBtns.camera?.classList.toggle('on', mode === 'camera');
    this.orbit.enabled = mode === 'orbit';
    if (mode === 'camera') this.applyCameraView();
    else {
      this.camera.clearViewOffset();
      this.camera.fov = 45;
      this.camera.updateProjectionMatrix();
      this.orbit.update();
    }
    if (this.frustum) this.frustum.visible = mode === 'orbit';
    // through the camera: the video frame behind a transparent scene, the floor as grid lines only
    this.scene.background = mode === 'camera' && this.bgSource ? null : this.background;
    this.groundPlane.visible = !(mode === 'camera' && this.bgSource);
    this.bg.hidden = !(mode === 'camera' && this.bgSource);
    this.drawBackground();
    this.dirty = true;
  }

  /** Through the camera: draw the 3d scene only inside the video's letterboxed rectangle (not over the bars beside it). */
  private clipToVideo() {
    const r = this.renderer, [W, H] = this.s.imageSize;
    if (this.mode !== 'camera' || !W || !H) { r.setScissorTest(false); return; }
    const size = r.getSize(this.v2);
    const k = Math.min(size.x / W, size.y / H), w = W * k, hh = H * k;
    r.setScissorTest(false);
    r.clear(); // the bars: cleared (transparent over the video canvas' bars)
    r.setScissor(Math.round((size.x - w) / 2), Math.round((size.y - hh) / 2), Math.round(w), Math.round(hh));
    r.setScissorTest(true);
  }
  private v2 = new THREE.Vector2();

  /** Show this video behind the scene in the camera view. */
  setBackgroundVideo(v: HTMLVideoElement | null) { this.bgSource = v; }

  /** Draw the video's current frame behind the scene, letterboxed like the video panel. */
  drawBackground() {
    const v = this.bgSource;
    if (this.mode !== 'camera' || !v || v.readyState < 2) return;
    const r = this.el.getBoundingClientRect();
    const w = Math.max(1, Math.round(r.width)), hh = Math.max(1, Math.round(r.height));
    if (this.bg.width !== w || this.bg.height !== hh) { this.bg.width = w; this.bg.height = hh; }
    const [W, H] = this.s.imageSize;
    const k = Math.min(w / W, hh / H);
    const ctx = this.bg.getContext('2d')!;
    ctx.fillStyle = '#0b0c0f';
    ctx.fillRect(0, 0, w, hh);
    ctx.drawImage(v, (w - W * k) / 2, (hh - H * k) / 2, W * k, H * k);
  }

  private saved: { pos: THREE.Vector3; target: THREE.Vector3 } | null = null;

  /** The three.js camera at the video camera: OpenCV (x right, y down, z forward) -> three (y up, -z forward). */
  private applyCameraView() {
    const s = this.s, T = s.T_world_cam, c = s.camera;
    if (!T || !c) return;
    const [W, H] = s.imageSize;
    this.m4.set(T[0][0], -T[0][1], -T[0][2], T[0][3], T[1][0], -T[1][1], -T[1][2], T[1][3],
      T[2][0], -T[2][1], -T[2][2], T[2][3], 0, 0, 0, 1);
    this.m4.decompose(this.camera.position, this.camera.quaternion, this.v3);
    // the video is letterboxed into the panel the same way: fit the image's full height or width
    const aspect = this.camera.aspect;
    const imgAspect = W / H;
    let viewH = H;
    if (aspect < imgAspect) viewH = W / aspect; // panel narrower than the video: fit the width
    this.camera.fov = (2 * Math.atan((viewH / 2) / c.fy) * 180) / Math.PI;
    // principal point off the image centre shifts the view
    const fullW = viewH * aspect, fullH = viewH;
    this.camera.setViewOffset(fullW, fullH, W / 2 - c.cx, H / 2 - c.cy, fullW, fullH);
    this.camera.updateProjectionMatrix();
    this.camera.updateMatrixWorld();
    this.dirty = true;
  }

  applyScene() {
    const g = this.s.scene.ground ?? {};
    const tilt = g.tilt_deg ?? [0, 0];
    if (this.gizmoTarget !== 'ground' || !this.gizmoDragging()) {
      this.ground.position.set(0, g.height_m ?? 0, 0);
      this.ground.rotation.set((tilt[0] * Math.PI) / 180, 0, (tilt[1] * Math.PI) / 180, 'ZYX');
    }
    this.groundUp.set(0, 1, 0).applyEuler(this.ground.rotation);
    const obs = this.s.scene.obstacles ?? [];
    while (this.obstacles.children.length > obs.length) this.obstacles.children[this.obstacles.children.length - 1].removeFromParent();
    obs.forEach((o, i) => {
      let m = this.obstacles.children[i] as THREE.Mesh | undefined;
      if (!m) { m = new THREE.Mesh(this.boxGeo, this.boxMat); this.obstacles.add(m); }
      if (this.gizmoTarget === i && this.gizmoDragging()) return;
      m.material = i === this.selected ? this.boxSelMat : this.boxMat;
      m.position.set(...o.center_m);
      m.scale.set(2 * o.half_extents_m[0], 2 * o.half_extents_m[1], 2 * o.half_extents_m[2]);
      const r = o.rotation_deg ?? [0, 0, 0];
      m.rotation.set((r[0] * Math.PI) / 180, (r[1] * Math.PI) / 180, (r[2] * Math.PI) / 180, 'ZYX');
    });
    if (typeof this.gizmoTarget === 'number' && !this.obstacles.children[this.gizmoTarget]) this.attachGizmo(null);
    this.dirty = true;
  }

  private gizmoDragging() { return (this.gizmo as any).dragging === true; }

  /** TransformControls on the ground (height: translate y; tilt: rotate x/z) or an obstacle. */
  attachGizmo(target: 'ground' | number | null, mode: 'translate' | 'rotate' | 'scale' = 'translate') {
    this.gizmoTarget = target;
    this.selected = typeof target === 'number' ? target : -1;
    if (target == null) { this.gizmo.detach(); this.applyScene(); return; }
    const obj = target === 'ground' ? this.ground : this.obstacles.children[target];
    if (!obj) { this.gizmo.detach(); return; }
    this.gizmo.attach(obj);
    this.gizmo.setMode(mode);
    if (target === 'ground') {
      this.gizmo.setSpace('world');
      this.gizmo.showX = mode === 'rotate';
      this.gizmo.showY = mode === 'translate';
      this.gizmo.showZ = mode === 'rotate';
    } else {
      this.gizmo.setSpace('world');
      this.gizmo.showX = this.gizmo.showY = this.gizmo.showZ = true;
    }
    this.applyScene();
    this.dirty = true;
  }

  /** Joint world positions drawn now (the test hook). */
  pose3d(track: 'physics' | 'kinematic'): number[][] | null {
    const t = this.drawn[track];
    const f = this.drawn.frame;
    if (!t || f < 0) return null;
    const out: number[][] = [];
    for (let j = 0; j < t.J; j++) {
      const o = (f * t.J + j) * 3;
      out.push([t.jointsWorld[o], t.jointsWorld[o + 1], t.jointsWorld[o + 2]]);
    }
    return out;
  }

  cameraPose() {
    return { position: this.camera.position.toArray(), quaternion: this.camera.quaternion.toArray() };
  }

  dispose() {
    cancelAnimationFrame(this.raf);
    this.ro.disconnect();
    this.off.forEach((f) => f());
    this.gizmo.detach();
    this.gizmo.dispose();
    this.orbit.dispose();
    this.physRig?.dispose();
    this.kinRig?.dispose();
    this.physStick?.dispose();
    this.kinStick?.dispose();
    this.frustum?.geometry.dispose();
    this.scene.traverse((o: any) => {
      if (o.geometry) o.geometry.dispose();
      if (o.material) (Array.isArray(o.material) ? o.material : [o.material]).forEach((m: THREE.Material) => m.dispose());
    });
    [this.physMat, this.kinMat, this.boxGeo, this.boxMat, this.boxSelMat].forEach((x) => x.dispose());
    this.renderer.dispose();
    this.renderer.forceContextLoss(); // browsers cap live WebGL contexts: free this one now
  }
}

function isSoftwareGL(): boolean {
  try {
    const c = document.createElement('canvas');
    const gl = (c.getContext('webgl2') ?? c.getContext('webgl')) as WebGLRenderingContext | null;
    if (!gl) return false;
    const ext = gl.getExtension('WEBGL_debug_renderer_info');
    const name = String(ext ? gl.getParameter(ext.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER));
    gl.getExtension('WEBGL_lose_context')?.loseContext();
    return /swiftshader|llvmpipe|software/i.test(name);
  } catch { return false; }
}

function hasCom(t: TrackData, f: number) {
  return t.com[f * 3] !== 0 || t.com[f * 3 + 1] !== 0 || t.com[f * 3 + 2] !== 0;
}
