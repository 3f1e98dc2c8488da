// The ovsg REST API from the page: one fetch wrapper that sends the API key, and Server-Sent Events
// read through fetch streaming (EventSource cannot send an X-API-Key header).

const KEY_STORAGE = "ovsg.apiKey";

export function apiKey() {
  return localStorage.getItem(KEY_STORAGE) || "";
}

export function setApiKey(key) {
  if (key) localStorage.setItem(KEY_STORAGE, key);
  else localStorage.removeItem(KEY_STORAGE);
}

export class ApiError extends Error {
  constructor(status, code, message) {
    super(`${status} ${code}: ${message}`);
    this.status = status;
    this.code = code;
  }
}

// askForKey() resolves to true when the user entered a key (then the request is sent again).
let askForKey = async () => false;
export function onMissingKey(handler) {
  askForKey = handler;
}

export async function api(path, options = {}) {
  for (let attempt = 0; ; attempt++) {
    const headers = new Headers(options.headers || {});
    if (apiKey()) headers.set("X-API-Key", apiKey());
    const response = await fetch(path, { ...options, headers });
    if (response.status === 401 && attempt === 0 && (await askForKey())) continue;
    if (!response.ok) {
      let code = "http_error", message = response.statusText;
      try {
        const body = await response.json();
        ({ code, message } = body.error);
      } catch (_) { /* not the API's JSON error */ }
      throw new ApiError(response.status, code, message);
    }
    return response;
  }
}

export async function apiJson(path, options) {
  return (await api(path, options)).json();
}

// Calls onEvent(name, data) for each event of a text/event-stream response until it ends.
export async function readEvents(path, onEvent, signal) {
  const response = await api(path, { signal, headers: { Accept: "text/event-stream" } });
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value;
    let end;
    while ((end = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      let name = "message", data = "";
      for (const line of block.split("\n")) {
        if (line.startsWith("event: ")) name = line.slice(7);
        else if (line.startsWith("data: ")) data += line.slice(6);
      }
      if (data) onEvent(name, JSON.parse(data));
    }
  }
}
