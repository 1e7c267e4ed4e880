// Tiny DOM helpers (no framework).
export function h<K extends keyof HTMLElementTagNameMap>(tag: K, attrs: Record<string, any> = {},
  ...children: (Node | string | null | undefined | false)[]): HTMLElementTagNameMap[K] {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v == null || v === false) continue;
    if (k === 'class') el.className = v;
    else if (k === 'testid') el.setAttribute('data-testid', v);
    else if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'style' && typeof v === 'object') Object.assign(el.style, v);
    else if (k in el && typeof v !== 'string') (el as any)[k] = v;
    else el.setAttribute(k, v === true ? '' : String(v));
  }
  for (const c of children) if (c != null && c !== false) el.append(c);
  return el;
}

/** An error message in plain words, role=alert, placed next to what caused it. */
export function errorBox(): { el: HTMLElement; show(msg: string | null): void } {
  // the testid is set only while a message is shown, so that tests find the error that is there
  const el = h('div', { class: 'error', role: 'alert', hidden: true });
  return {
    el,
    show(msg) {
      el.textContent = msg ?? '';
      el.hidden = !msg;
      if (msg) el.setAttribute('data-testid', 'error');
      else el.removeAttribute('data-testid');
    },
  };
}

export function isTyping(e: Event): boolean {
  const t = e.target as HTMLElement | null;
  if (!t) return false;
  const tag = t.tagName;
  if (tag === 'INPUT') {
    const type = ((t as HTMLInputElement).type || 'text').toLowerCase();
    return !['checkbox', 'radio', 'button', 'submit', 'reset', 'range', 'file', 'color'].includes(type);
  }
  return tag === 'TEXTAREA' || tag === 'SELECT' || t.isContentEditable;
}
