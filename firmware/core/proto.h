/* The serial protocol's constants (docs/protocol.md): message types and payload lengths,
 * status flags, fault codes, ranges and limits. The same values as
 * firmware_bridge/messages.py; a test compares the two. */
#ifndef FW_PROTO_H
#define FW_PROTO_H

#include <stdint.h>

#define PROTO_VERSION 3u        /* the highest version this firmware speaks */
#define PROTO_VERSION_OLDEST 2u /* and the oldest: a HELLO of 2 opens a version-2 session */

/* Frames: type, seq, payload, CRC-16 little-endian; COBS-stuffed, 0x00-delimited. */
#define PROTO_HEADER_BYTES 2u
#define PROTO_CRC_BYTES 2u
#define PROTO_MAX_PAYLOAD_BYTES 38u
#define PROTO_MAX_FRAME_BYTES (PROTO_HEADER_BYTES + PROTO_MAX_PAYLOAD_BYTES + PROTO_CRC_BYTES)
#define PROTO_MAX_STUFFED_BYTES (PROTO_MAX_FRAME_BYTES + 1u) /* 43: one COBS code byte more */
#define PROTO_MAX_WIRE_BYTES (PROTO_MAX_STUFFED_BYTES + 1u)  /* and the 0x00 delimiter */

enum proto_type {
    MSG_HELLO = 0x01,
    MSG_SET_WHEEL_SPEEDS = 0x02,
    MSG_STOP = 0x03,
    MSG_CONFIGURE = 0x04,
    MSG_PING = 0x05,
    MSG_GET_STATS = 0x06,
    MSG_SET_WIRING = 0x07, /* version 3 */
    MSG_HELLO_REPLY = 0x81,
    MSG_TELEMETRY = 0x82,
    MSG_PONG = 0x83,
    MSG_FAULT = 0x84,
    MSG_STATS = 0x85,
    MSG_CONFIGURE_REPLY = 0x86 /* version 3 */
};

#define LEN_HELLO 1u
#define LEN_SET_WHEEL_SPEEDS 8u
#define LEN_STOP 0u
#define LEN_CONFIGURE 4u
#define LEN_PING 4u
#define LEN_GET_STATS 0u
#define LEN_HELLO_REPLY 27u
#define LEN_TELEMETRY 38u
#define LEN_PONG 8u
#define LEN_FAULT 7u
#define LEN_STATS_V2 34u
#define LEN_STATS 36u /* version 3: rx_duplicates at the end */
#define LEN_SET_WIRING 1u
#define LEN_CONFIGURE_REPLY 8u

/* SET_WIRING.flags (version 3): what the host corrects of the robot's wiring */
#define WIRING_LEFT_MOTOR_REVERSED 0x01u
#define WIRING_RIGHT_MOTOR_REVERSED 0x02u
#define WIRING_LEFT_ENCODER_REVERSED 0x04u
#define WIRING_RIGHT_ENCODER_REVERSED 0x08u
#define WIRING_SWAPPED 0x10u
#define WIRING_ALL 0x1Fu

/* Telemetry.status */
#define STATUS_WATCHDOG_TRIPPED 0x01u
#define STATUS_MOTOR_FAULT 0x02u
#define STATUS_SPEED_LIMITED 0x04u
#define STATUS_STOPPED 0x08u
#define STATUS_RX_ERROR 0x10u

/* Fault.code */
#define FAULT_NON_FINITE_COMMAND 1u
#define FAULT_CONFIG_OUT_OF_RANGE 2u
#define FAULT_MOTOR_FAULT 3u
#define FAULT_UNEXPECTED_MESSAGE 4u
#define FAULT_HANDSHAKE_REQUIRED 5u

/* CONFIGURE ranges, inclusive */
#define WATCHDOG_MS_MIN 10u
#define WATCHDOG_MS_MAX 10000u
#define TELEMETRY_HZ_MIN 1u
#define TELEMETRY_HZ_MAX 1000u

/* The telemetry stream may use at most 3/4 of the UART's bytes (10 bits each, 8N1). */
#define TELEMETRY_LINK_SHARE_NUM 3u
#define TELEMETRY_LINK_SHARE_DEN 4u

/* FAULT replies: a token bucket, a burst of 5 refilled at 20 a second. */
#define FAULT_REPLY_BURST 5u
#define FAULT_REPLIES_PER_S 20u

/* Receiver rejections, in the order of the checks (protocol section 2). */
enum proto_reject {
    REJECT_NONE = 0,
    REJECT_OVERSIZE,
    REJECT_STUFFING,
    REJECT_BAD_LENGTH,
    REJECT_BAD_CRC,
    REJECT_UNKNOWN_TYPE,
    REJECT_VERSION
};

/* The payload length of `type` in protocol `version`, or -1 for a type that version does
 * not define. */
int8_t proto_payload_length(uint8_t type, uint8_t version);

#endif
