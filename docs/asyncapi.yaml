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
        description: |
          A ready region; optional. Without it the session searches the ready regions the prior reaches
          (query `prior_lat`, `prior_lon`, `prior_radius_m`, all three or none), every ready one without a
          prior, at most VNPS_MAX_SEARCH_REGIONS (more: an `invalid_input` refusal), until one locks, and
          hands its track over to a neighbouring or overlapping region as the flight nears its region's edge
          (the fixes' `region_id` and `crs` then change). `handover=true` lets a stream opened on a region do
          the same; without it such a stream stays on its region. A prior with `region_id` is refused.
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
          region_id: {type: string, description: "the region named, else the first candidate (nearest the prior)"}
          regions: {type: array, items: {type: string}, description: the regions searched until the track locks}
          handover: {type: boolean, description: whether the track may move to another region}
    frameHeader:
      payload:
        type: object
        required: [type, seq, t]
        properties:
          type: {const: frame}
          seq: {type: integer, description: the station's frame number, echoed in the answer}
          t: {type: number, description: "capture time, seconds (any epoch, at most 1e11 in size), greater than the previous frame's; otherwise an invalid_input error, the session untouched"}
          altitude_m: {type: [number, "null"], description: "camera height above ground, 0.5..20000 m"}
          heading_deg: {type: [number, "null"], description: bearing the image top faces, clockwise from north}
          hfov_deg: {type: [number, "null"],
                     description: "horizontal field of view, 1..170 deg (default: VNPS_DEFAULT_HFOV_DEG)"}
          time_usec: {type: [integer, "null"], minimum: 0, maximum: 4102444800000000,
                      description: "capture time, microseconds since the Unix epoch (UTC), before 2100"}
          altitude_msl_m: {type: [number, "null"], description: "altitude above mean sea level, passed through to the fix"}
          roll_deg:
            type: [number, "null"]
            minimum: -45
            maximum: 45
            description: |
              Camera roll away from nadir, degrees: right side down positive, the optical axis tilts towards
              the image's left edge. Angles are applied yaw (`heading_deg`), then pitch, then roll; a gimbal's
              roll as it reports it; a camera fixed to the airframe looking down with its image top at the
              nose: the vehicle's roll. Absent with `pitch_deg` too: not known (the fix says how it was
              handled, `attitude_source`); one of the two absent counts as 0. A non-finite value, more than
              45 degrees, or a tilt (the angle of the optical axis from the vertical) plus half the HFOV
              (`hfov_deg`, else the server's default) of 75 degrees or more gets an `invalid_input` error for
              that frame; the session is not touched and the stream goes on.
          pitch_deg:
            type: [number, "null"]
            minimum: -45
            maximum: 45
            description: |
              Camera pitch away from nadir, degrees: nose up positive, the optical axis tilts towards the
              image top. A gimbal: its pitch + 90 (-90, looking straight down, is 0); a camera fixed to the
              airframe: the vehicle's pitch. Checked as `roll_deg`.
          tilt_sigma_deg:
            type: [number, "null"]
            exclusiveMinimum: 0
            maximum: 30
            description: |
              1-sigma of the camera's tilt, degrees: of the sent `roll_deg` / `pitch_deg` when they are sent
              (default 0.7, a gimbal's IMU), else of the tilt nobody measured (default 2, a stabilised camera;
              5-10 for a camera fixed to a multirotor). It widens `uncertainty_m` by about height x tan(sigma).
              Out of range: an `invalid_input` error for that frame.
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
          lat: {type: [number, "null"], description: "the camera's nadir: the ground point vertically below it"}
          lon: {type: [number, "null"], description: "the camera's nadir"}
          x: {type: [number, "null"], description: "the camera's nadir: easting, working CRS, metres"}
          y: {type: [number, "null"], description: "the camera's nadir: northing, working CRS, metres"}
          crs: {type: string}
          confidence: {type: number, minimum: 0, maximum: 1}
          uncertainty_m: {type: [number, "null"]}
          heading_deg: {type: [number, "null"]}
          altitude_m: {type: [number, "null"]}
          region_id: {type: string}
          method: {type: [string, "null"], description: "the registration that placed the frame: orientation or keypoints; odometry for a tracked frame the filter carried between registrations"}
          reason: {type: [string, "null"], description: "without region_id: why no fix (two regions lock on different places)"}
          candidates:
            type: array
            items:
              type: object
              required: [lat, lon, score]
              properties: {lat: {type: number}, lon: {type: number}, score: {type: number}}
          timing_ms: {type: object, additionalProperties: {type: number}}
          velocity_mps:
            oneOf:
              - type: "null"
              - type: object
                required: [east, north]
                properties: {east: {type: number}, north: {type: number}}
            description: the track filter's velocity, m/s, true north
          speed_accuracy_mps: {type: [number, "null"]}
          covariance_m2:
            oneOf:
              - type: "null"
              - type: object
                required: [ee, en, nn]
                properties: {ee: {type: number}, en: {type: number}, nn: {type: number}}
            description: 1-sigma position covariance, east/north, m^2
          time_usec: {type: [integer, "null"], description: "capture time, microseconds since the Unix epoch (UTC)"}
          altitude_msl_m: {type: [number, "null"]}
          yaw_deg: {type: [number, "null"], description: "vehicle yaw: heading_deg minus camera_yaw_offset_deg"}
          image_center:
            oneOf:
              - type: "null"
              - type: object
                required: [lat, lon, x, y]
                properties: {lat: {type: number}, lon: {type: number}, x: {type: number}, y: {type: number}}
            description: |
              The ground point under the image centre (the principal point); the nadir itself for a nadir
              view; null without a position.
          attitude:
            oneOf:
              - type: "null"
              - type: object
                required: [roll_deg, pitch_deg, yaw_deg]
                properties: {roll_deg: {type: number}, pitch_deg: {type: number}, yaw_deg: {type: number}}
            description: |
              The camera attitude the fix used (conventions of the frame header's `roll_deg` / `pitch_deg`;
              `yaw_deg` is the camera's heading, the bearing of the image top); null when not known.
          attitude_source:
            enum: [telemetry, estimated, fused, assumed, null]
            description: |
              `telemetry`: the station's `roll_deg` / `pitch_deg`; `estimated`: from the frame against the map;
              `fused`: both, weighted by their variances (when they agree within 3 sigma);
              `assumed`: neither, treated as a nadir view with the uncertainty widened for the tilt it may have.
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
              session goes on. `invalid_input`: the header's telemetry is out of range (an altitude, an HFOV,
              a roll or pitch that is not finite, beyond 45 degrees or too tilted for the HFOV); only that
              frame is refused. `unauthorized` after the handshake: the key was revoked (then 1008).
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
