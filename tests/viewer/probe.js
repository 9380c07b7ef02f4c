// What every panel of a Lichtblick page shows, read in one call (Playwright's page.evaluate):
// its box on the page, its text, the errors of its settings tree (what the settings sidebar
// marks with an error icon) and its logs (the panel's "Show logs" list). The settings trees
// live in the app's panel-state store (a zustand store handed down by a React context) and
// the logs in a hook of each panel's frame; both are found by walking React's fiber tree
// from the root, so no panel needs a click (each click waits for a busy page to paint).
() => {
  const root = document.getElementById("root");
  const containerKey = Object.keys(root).find((k) => k.startsWith("__reactContainer"));
  const PANEL = "panel-mouseenter-container";
  const panelIdOf = (el) => {
    const id = el.getAttribute && el.getAttribute("data-testid");
    return id && id.startsWith(PANEL) ? id.split(" ").slice(1).join(" ") : undefined;
  };
  const isLogList = (a) =>
    Array.isArray(a) && a.length > 0 && a[0] && typeof a[0] === "object" && "message" in a[0];
  // The panel a fiber's hook belongs to: the first panel container rendered under it.
  const panelBelow = (fiber) => {
    const stack = fiber.child ? [fiber.child] : [];
    while (stack.length) {
      const f = stack.pop();
      if (f.stateNode instanceof Element) {
        const id = panelIdOf(f.stateNode);
        if (id) return id;
      }
      if (f.sibling) stack.push(f.sibling);
      if (f.child) stack.push(f.child);
    }
    return undefined;
  };
  let store;
  const logs = {};
  const stack = containerKey ? [root[containerKey]] : [];
  while (stack.length) {
    const f = stack.pop();
    const value = f.memoizedProps && f.memoizedProps.value;
    if (!store && value && typeof value.getState === "function" && value.getState().settingsTrees) {
      store = value;
    }
    for (let h = f.memoizedState, i = 0; h && typeof h === "object" && "next" in h && i < 64; i++) {
      if (isLogList(h.memoizedState)) {
        const id = panelBelow(f);
        if (id) logs[id] = h.memoizedState.map((e) => JSON.stringify(e));
      }
      h = h.next;
    }
    if (f.sibling) stack.push(f.sibling);
    if (f.child) stack.push(f.child);
  }
  const trees = store ? store.getState().settingsTrees : {};
  const errorsOf = (tree) => {
    const out = [];
    const walk = (node, path) => {
      if (!node || typeof node !== "object") return;
      if (node.error) out.push(`${path}: ${node.error}`);
      for (const [k, field] of Object.entries(node.fields || {})) {
        if (field && field.error) out.push(`${path}.${k}: ${field.error}`);
      }
      for (const [k, child] of Object.entries(node.children || {})) walk(child, `${path}/${k}`);
    };
    for (const [k, node] of Object.entries((tree && tree.nodes) || {})) walk(node, k);
    return out;
  };
  const panels = {};
  for (const el of document.querySelectorAll(`[data-testid^="${PANEL}"]`)) {
    const id = panelIdOf(el);
    const r = el.getBoundingClientRect();
    panels[id] = {
      box: [Math.round(r.left), Math.round(r.top), Math.round(r.width), Math.round(r.height)],
      text: el.innerText,
      errors: id in trees ? errorsOf(trees[id]) : null,
      logs: logs[id] || [],
    };
  }
  const time = document.querySelector('[data-testid="PlaybackTime-text"]');
  return {
    panels,
    store: Boolean(store),
    text: document.body.innerText,
    time: time ? time.innerText || time.value || "" : "",
  };
};
