/* Payload lengths by message type (docs/protocol.md, section 9). */
#include "proto.h"

int8_t proto_payload_length(uint8_t type) {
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
    default: return -1;
    }
}
