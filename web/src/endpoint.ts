//! Where the console may connect: only to the server that served the page, so a crafted link
//! (`?ws=wss://elsewhere/x`) cannot send the access token to another host.

/** The WebSocket endpoint `asked` resolves to when it is on the page's own origin (a path such
 * as `/ws`, or the same host and port over ws/wss); null for anything else. */
export function wsEndpoint(asked: string | null, pageHref: string): string | null {
  if (asked === null || asked === "") return null;
  let page: URL;
  let u: URL;
  try {
    page = new URL(pageHref);
    u = new URL(asked, page);
  } catch {
    return null;
  }
  const scheme: Record<string, string> = { "http:": "ws:", "https:": "wss:" };
  const want = scheme[page.protocol];
  const protocol = scheme[u.protocol] ?? u.protocol;
  if (protocol !== want || u.host !== page.host || u.username !== "" || u.password !== "") return null;
  return u.pathname + u.search;
}
