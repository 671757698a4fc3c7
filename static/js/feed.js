// The live feed: one WebSocket to /v1/events, reconnected with a back-off when it drops.

import { websocketUrl } from "./api.js";

export class Feed {
  /** onEvent(message) for every message; onStatus(state) with connecting / live / reconnecting / refused;
   *  onHello() each time the feed is (re)established. */
  constructor({ onEvent, onStatus, onHello }) {
    this.onEvent = onEvent;
    this.onStatus = onStatus;
    this.onHello = onHello;
    this.socket = null;
    this.delay = 1000;
    this.timer = null;
    this.everConnected = false;
  }

  connect() {
    clearTimeout(this.timer);
    if (this.socket) {
      this.socket.onclose = null;
      this.socket.close();
    }
    this.onStatus(this.everConnected ? "reconnecting" : "connecting");
    const socket = new WebSocket(websocketUrl("/v1/events"));
    this.socket = socket;
    socket.onmessage = (message) => {
      const event = JSON.parse(message.data);
      if (event.type === "hello") {
        this.everConnected = true;
        this.delay = 1000;
        this.onStatus("live");
        if (this.onHello) this.onHello();
      } else if (event.type === "error") {
        this.onStatus("refused", event.message);
      } else {
        this.onEvent(event);
      }
    };
    socket.onclose = (close) => {
      if (close.code === 1008) return; // refused (bad key): wait for a new key
      this.onStatus("reconnecting");
      this.timer = setTimeout(() => this.connect(), this.delay);
      this.delay = Math.min(this.delay * 2, 15000);
    };
  }
}
