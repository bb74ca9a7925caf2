//! A small, strict XML reader for GPX and KML: elements, attributes, text, CDATA, comments.
//!
//! It is here so that imports behave the same in the browser and in the unit tests (Node has no
//! DOMParser), and so that a malformed file fails with its line number.

export interface XmlElement {
  /** The local name, without any namespace prefix. */
  name: string;
  attrs: Record<string, string>;
  children: XmlElement[];
  text: string;
}

const ENTITIES: Record<string, string> = { amp: "&", lt: "<", gt: ">", quot: '"', apos: "'" };

function unescape(s: string, line: () => number): string {
  return s.replace(/&(#x[0-9a-fA-F]+|#[0-9]+|[a-zA-Z]+);/g, (all, e: string) => {
    if (e[0] === "#") {
      const code = e[1] === "x" ? parseInt(e.slice(2), 16) : parseInt(e.slice(1), 10);
      return String.fromCodePoint(code);
    }
    const v = ENTITIES[e];
    if (v === undefined) throw new Error(`XML line ${line()}: unknown entity ${all}`);
    return v;
  });
}

const local = (n: string) => n.slice(n.indexOf(":") + 1);

export function parseXml(src: string): XmlElement {
  let i = 0;
  const lineAt = (at: number) => src.slice(0, at).split("\n").length;
  const root: XmlElement = { name: "#document", attrs: {}, children: [], text: "" };
  const stack: { el: XmlElement; raw: string }[] = [{ el: root, raw: "#document" }];
  const top = () => stack[stack.length - 1].el;
  while (i < src.length) {
    const lt = src.indexOf("<", i);
    const textEnd = lt < 0 ? src.length : lt;
    if (textEnd > i) {
      const text = src.slice(i, textEnd);
      if (stack.length === 1) {
        if (text.trim()) throw new Error(`XML line ${lineAt(i)}: text outside the root element`);
      } else top().text += unescape(text, () => lineAt(i));
    }
    if (lt < 0) break;
    i = lt;
    if (src.startsWith("<!--", i)) {
      const end = src.indexOf("-->", i);
      if (end < 0) throw new Error(`XML line ${lineAt(i)}: unterminated comment`);
      i = end + 3;
    } else if (src.startsWith("<![CDATA[", i)) {
      const end = src.indexOf("]]>", i);
      if (end < 0) throw new Error(`XML line ${lineAt(i)}: unterminated CDATA`);
      top().text += src.slice(i + 9, end);
      i = end + 3;
    } else if (src.startsWith("<?", i)) {
      const end = src.indexOf("?>", i);
      if (end < 0) throw new Error(`XML line ${lineAt(i)}: unterminated processing instruction`);
      i = end + 2;
    } else if (src.startsWith("<!", i)) {
      const end = src.indexOf(">", i);
      if (end < 0) throw new Error(`XML line ${lineAt(i)}: unterminated declaration`);
      i = end + 1;
    } else if (src.startsWith("</", i)) {
      const end = src.indexOf(">", i);
      if (end < 0) throw new Error(`XML line ${lineAt(i)}: unterminated closing tag`);
      const raw = src.slice(i + 2, end).trim();
      const open = stack.pop();
      if (!open || stack.length === 0 || open.raw !== raw) {
        throw new Error(`XML line ${lineAt(i)}: </${raw}> does not close <${open?.raw ?? "nothing"}>`);
      }
      i = end + 1;
    } else {
      const m = /^<([A-Za-z_][\w.:-]*)((?:\s+[A-Za-z_][\w.:-]*\s*=\s*(?:"[^"]*"|'[^']*'))*)\s*(\/?)>/.exec(src.slice(i, i + 4096));
      if (!m) throw new Error(`XML line ${lineAt(i)}: malformed tag`);
      const attrs: Record<string, string> = {};
      const re = /([A-Za-z_][\w.:-]*)\s*=\s*(?:"([^"]*)"|'([^']*)')/g;
      let a: RegExpExecArray | null;
      const at = i;
      while ((a = re.exec(m[2])) !== null) attrs[local(a[1])] = unescape(a[2] ?? a[3] ?? "", () => lineAt(at));
      const el: XmlElement = { name: local(m[1]), attrs, children: [], text: "" };
      if (stack.length === 1 && root.children.length > 0) {
        throw new Error(`XML line ${lineAt(i)}: a second root element <${m[1]}>`);
      }
      top().children.push(el);
      if (!m[3]) stack.push({ el, raw: m[1] });
      i += m[0].length;
    }
  }
  if (stack.length > 1) throw new Error(`XML: <${stack[stack.length - 1].raw}> is never closed`);
  const doc = root.children[0];
  if (!doc) throw new Error("XML: no root element");
  return doc;
}

/** Every descendant element with this local name, in document order. */
export function findAll(el: XmlElement, name: string, out: XmlElement[] = []): XmlElement[] {
  for (const c of el.children) {
    if (c.name === name) out.push(c);
    findAll(c, name, out);
  }
  return out;
}

export function child(el: XmlElement, name: string): XmlElement | undefined {
  return el.children.find((c) => c.name === name);
}

export function escapeXml(s: string): string {
  return s.replace(/[&<>"']/g, (c) => `&${{ "&": "amp", "<": "lt", ">": "gt", '"': "quot", "'": "apos" }[c]};`);
}
