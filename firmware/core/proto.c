/* Payload lengths by message type and protocol version (docs/protocol.md, section 9). */
#include "proto.h"

int8_t proto_payload_length(uint8_t type, uint8_t version) {
    if (version < 3u) {
        if (type == MSG_SET_WIRING || type == MSG_CONFIGURE_REPLY)
            return -1;
        if (type == MSG_STATS)
            return LEN_STATS_V2;
    }
    switch (type) {
    case MSG_HELLO: return LEN_HELLO;
    case MSG_SET_WHEEL_SPEEDS: return LEN_SET_WHEEL_SPEEDS;
    case MSG_STOP: return LEN_STOP;
    case MSG_CONFIGURE: return LEN_CONFIGURE;
    case MSG_PING: return LEN_PING;
    case MSG_GET_STATS: return LEN_GET_STATS;
    case MSG_HELLO_REPLY: return LEN_HELLO_REPLY;
    case MSG_TELEMETRY: return LEN_TELEMETRY;
    case MSG_PONG: return LEN_PONG;
    case MSG_FAULT: return LEN_FAULT;
    case MSG_STATS: return LEN_STATS;
    case MSG_SET_WIRING: return LEN_SET_WIRING;
    case MSG_CONFIGURE_REPLY: return LEN_CONFIGURE_REPLY;
    default: return -1;
    }
}
