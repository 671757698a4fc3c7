asyncapi: 3.0.0
info:
  title: VNPS WebSockets
  version: 0.1.0
  description: |
    The two WebSocket endpoints of VNPS: `/v1/stream` (a ground station streams frames and gets fixes) and
    `/v1/events` (the viewer's live feed). The REST API is described by the server's own OpenAPI document
    (`/openapi.json`). Every JSON message is a text frame; each frame's image is one binary message.

    Authentication: `Authorization: Bearer <key>` or `?token=<key>` (browsers cannot set headers on a
    WebSocket). A refused connection gets one `error` message and is closed with code 1008 (policy) or 1013
    (try again later: the session limit). With auth off (loopback only), a handshake whose `Origin` is
    another site, or whose `Host` is not a loopback name, is refused with HTTP 403.

    Closing codes: 1000 after `idle`; 1008 after a refusal or when the connection's key is revoked
    (an `error` with code `unauthorized` comes first); 1009 for a message over twice VNPS_MAX_IMAGE_MB
    (frames up to that size get a `too_large` error and the stream goes on); 1013 at the session limit.
defaultContentType: application/json
servers:
  local:
    host: 127.0.0.1:8000
    protocol: ws
    description: "`vnps serve` with its defaults"
channels:
  stream:
    address: /v1/stream?region_id={region_id}
    parameters:
      region_id:
        description: a ready region
    messages:
      session: {$ref: '#/components/messages/session'}
      frameHeader: {$ref: '#/components/messages/frameHeader'}
      frameImage: {$ref: '#/components/messages/frameImage'}
      fix: {$ref: '#/components/messages/fix'}
      error: {$ref: '#/components/messages/error'}
  events:
    address: /v1/events
    messages:
      hello: {$ref: '#/components/messages/hello'}
      sessionOpen: {$ref: '#/components/messages/sessionOpen'}
      feedFix: {$ref: '#/components/messages/feedFix'}
      sessionClosed: {$ref: '#/components/messages/sessionClosed'}
      job: {$ref: '#/components/messages/job'}
      region: {$ref: '#/components/messages/region'}
      regionDeleted: {$ref: '#/components/messages/regionDeleted'}
      error: {$ref: '#/components/messages/error'}
operations:
  sendFrame:
    action: receive
    channel: {$ref: '#/channels/stream'}
    summary: |
      The station sends a `frame` header, then the image as one binary message. When frames come faster
      than they are processed, the newest waiting frame replaces the older one (counted in `skipped`).
      A session without a frame for VNPS_SESSION_IDLE_S gets `idle` and is closed: text messages alone do
      not keep it open. Open sessions count against VNPS_MAX_SESSIONS until their socket closes.
    messages:
      - $ref: '#/channels/stream/messages/frameHeader'
      - $ref: '#/channels/stream/messages/frameImage'
  answerFrame:
    action: send
    channel: {$ref: '#/channels/stream'}
    summary: "`session` once, then one `fix` or `error` per frame (and `error` for bad messages)."
    messages:
      - $ref: '#/channels/stream/messages/session'
      - $ref: '#/channels/stream/messages/fix'
      - $ref: '#/channels/stream/messages/error'
  feed:
    action: send
    channel: {$ref: '#/channels/events'}
    summary: "`hello` once, then events as they happen; job events only for operator keys (or auth off)."
    messages:
      - $ref: '#/channels/events/messages/hello'
      - $ref: '#/channels/events/messages/sessionOpen'
      - $ref: '#/channels/events/messages/feedFix'
      - $ref: '#/channels/events/messages/sessionClosed'
      - $ref: '#/channels/events/messages/job'
      - $ref: '#/channels/events/messages/region'
      - $ref: '#/channels/events/messages/regionDeleted'
      - $ref: '#/channels/events/messages/error'
components:
  messages:
    session:
      payload:
        type: object
        required: [type, session_id, region_id]
        properties:
          type: {const: session}
          session_id: {type: string}
          region_id: {type: string}
    frameHeader:
      payload:
        type: object
        required: [type, seq, t]
        properties:
          type: {const: frame}
          seq: {type: integer, description: the station's frame number, echoed in the answer}
          t: {type: number, description: "capture time, seconds (any epoch, increasing)"}
          altitude_m: {type: [number, "null"], description: "camera height above ground, 0.5..20000 m"}
          heading_deg: {type: [number, "null"], description: bearing the image top faces, clockwise from north}
          hfov_deg: {type: [number, "null"], description: "horizontal field of view, 1..170 deg"}
    frameImage:
      contentType: application/octet-stream
      payload:
        type: string
        format: binary
        description: |
          JPEG, PNG or TIFF, at most VNPS_MAX_IMAGE_MB and VNPS_MAX_IMAGE_PIXELS (read from the header
          before decoding: larger gets `too_large`).
    fix:
      payload:
        type: object
        required: [type, seq, t, status, match, accepted, skipped, session_id, latency_ms, region_id, crs,
                   confidence, candidates, timing_ms]
        properties:
          type: {const: fix}
          seq: {type: integer}
          t: {type: number}
          status: {enum: [initializing, tracking, lost], description: the session's tracking state}
          match: {enum: [ok, ambiguous, no_match], description: this frame's own match}
          accepted: {type: boolean, description: whether this frame's measurement was fused}
          skipped: {type: integer, description: frames superseded by a newer one before this one}
          session_id: {type: string}
          latency_ms: {type: number, description: from the frame's arrival to this answer}
          lat: {type: [number, "null"]}
          lon: {type: [number, "null"]}
          x: {type: [number, "null"], description: "easting, working CRS, metres"}
          y: {type: [number, "null"], description: "northing, working CRS, metres"}
          crs: {type: string}
          confidence: {type: number, minimum: 0, maximum: 1}
          uncertainty_m: {type: [number, "null"]}
          heading_deg: {type: [number, "null"]}
          altitude_m: {type: [number, "null"]}
          region_id: {type: string}
          candidates:
            type: array
            items:
              type: object
              required: [lat, lon, score]
              properties: {lat: {type: number}, lon: {type: number}, score: {type: number}}
          timing_ms: {type: object, additionalProperties: {type: number}}
    error:
      payload:
        type: object
        required: [type, code, message]
        properties:
          type: {const: error}
          seq: {type: [integer, "null"], description: the frame it answers, when there is one}
          code:
            enum: [bad_message, missing_image, unexpected_binary, bad_image, too_large, invalid_input, not_found,
                   not_ready, unauthorized, forbidden, busy, idle, internal]
            description: |
              `internal`: the frame could not be processed (logged on the server with `trace_id`); the
              session goes on. `unauthorized` after the handshake: the key was revoked (then 1008).
          message: {type: string}
          trace_id: {type: string, description: "with `internal`: the id of the server's log line"}
    hello:
      payload:
        type: object
        required: [type, jobs, poll_s]
        properties:
          type: {const: hello}
          jobs: {type: boolean, description: whether job events follow}
          poll_s: {type: number}
    sessionOpen:
      payload:
        type: object
        required: [type, session_id, region_id]
        properties: {type: {const: session_open}, session_id: {type: string}, region_id: {type: string}}
    feedFix:
      payload:
        type: object
        required: [type, session_id, seq, t, status]
        description: a stream's `fix` relayed without its candidates
        properties:
          type: {const: fix}
          session_id: {type: string}
          seq: {type: integer}
          t: {type: number}
          status: {enum: [initializing, tracking, lost]}
          lat: {type: [number, "null"]}
          lon: {type: [number, "null"]}
          confidence: {type: number}
          uncertainty_m: {type: [number, "null"]}
          heading_deg: {type: [number, "null"]}
          latency_ms: {type: number}
    sessionClosed:
      payload:
        type: object
        required: [type, session_id, region_id]
        properties: {type: {const: session_closed}, session_id: {type: string}, region_id: {type: string}}
    job:
      payload:
        type: object
        required: [type, job]
        properties:
          type: {const: job}
          job: {type: object, description: "JobPublic, as `GET /v1/jobs/{id}` returns it"}
    region:
      payload:
        type: object
        required: [type, region]
        properties:
          type: {const: region}
          region: {type: object, description: "RegionPublic, as `GET /v1/regions/{id}` returns it"}
    regionDeleted:
      payload:
        type: object
        required: [type, region_id]
        properties: {type: {const: region_deleted}, region_id: {type: string}}
