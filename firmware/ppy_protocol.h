/*
 * ppybench serial DAQ, protocol v1 (document revision 1.2): the device side in portable C99.
 *
 * Framing (COBS with a 0x00 delimiter), CRC-32C, every frame of v1 and of the extension LOOP
 * (§14; its device side is ppy_loop.h), a stream decoder, and the v1 device state machine with
 * its watchdog. No heap, no floating-point arithmetic (LOOP's f64/f32 fields are copied as
 * IEEE 754 bit patterns), no hardware:
 * the board code (see docs/firmware.md) feeds it received bytes, a microsecond clock and
 * sensor readings, sends what it returns and drives the DAC to ppy_device_dac_uv().
 *
 * The specification is docs/protocol.md; firmware/test/vectors.txt holds the byte vectors
 * this code and the host (Rust) are both checked against.
 */
#ifndef PPY_PROTOCOL_H
#define PPY_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PPY_PROTOCOL_VERSION 1u
#define PPY_MAX_RATE_HZ 1000u
#define PPY_MIN_PERIOD_US 1000u
/* No SET_VOLTAGE for this long: 0 V. */
#define PPY_WATCHDOG_US 100000u
/* The longest period CONFIGURE accepts: half the watchdog (document revision 1.1). */
#define PPY_MAX_PERIOD_US 50000u
/* No SET_VOLTAGE for this long: streaming stops (fatal ERROR WATCHDOG_STOP). */
#define PPY_SILENCE_STOP_US 1000000u
#define PPY_SERIAL_LEN 16
/* Longest payload (type byte and body): LOOP_SAMPLE_EST (43; v1's longest, ID, is 37). */
#define PPY_MAX_PAYLOAD 43
/* Longest COBS frame a decoder accepts, delimiter excluded. */
#define PPY_MAX_ENCODED 64
/* Buffer size that holds any encoded frame with its delimiter. */
#define PPY_MAX_WIRE (PPY_MAX_PAYLOAD + 4 + 2)

/* Frame types: host -> device below 0x80, device -> host from 0x80. */
#define PPY_HELLO 0x01u
#define PPY_CONFIGURE 0x02u
#define PPY_START 0x03u
#define PPY_STOP 0x04u
#define PPY_SET_VOLTAGE 0x05u
#define PPY_HEARTBEAT 0x06u
/* Extension LOOP (§14). */
#define PPY_CAPS 0x07u
#define PPY_LOOP_PARAM 0x08u
#define PPY_LOOP_START 0x09u
#define PPY_LOOP_ACK 0x0Au
#define PPY_LOOP_STATUS_Q 0x0Bu
/* Extension CAL (§15). */
#define PPY_CAL_GET 0x0Cu
#define PPY_CAL_SET 0x0Du
#define PPY_TEST_HOLD 0x0Eu
#define PPY_SENSE_EVERY 0x0Fu
#define PPY_ID 0x81u
#define PPY_ACK 0x82u
#define PPY_SAMPLE 0x83u
#define PPY_HEARTBEAT_ECHO 0x84u
#define PPY_ERROR 0x85u
#define PPY_CAPS_INFO 0x86u
#define PPY_LOOP_SAMPLE 0x87u
#define PPY_LOOP_SAMPLE_EST 0x88u
#define PPY_LOOP_STATUS 0x89u
#define PPY_CAL_INFO 0x8Au
#define PPY_SENSE 0x8Bu
#define PPY_HOLD_END 0x8Cu

/* SAMPLE status bits. */
#define PPY_ST_STALE 0x0001u     /* the answer to the previous sample had not arrived */
#define PPY_ST_WATCHDOG 0x0002u  /* the watchdog holds 0 V */
#define PPY_ST_CLAMPED 0x0004u   /* the voltage held was clamped to the range */
#define PPY_ST_RX_ERROR 0x0008u  /* a bad frame was discarded since the last sample */
#define PPY_ST_OVERRANGE 0x0010u /* the sensor reading is at the end of its range */
/* Loop samples only (§14.1). */
#define PPY_ST_P_BOUND 0x0020u    /* the estimator's bound on P acts at this sample */
#define PPY_ST_ABOVE_WARN 0x0040u /* |v| > v_warn */
#define PPY_ST_HOST_QUIET 0x0080u /* no host frame for more than 1 s */

/* ERROR codes; bit 7 set: fatal, streaming has stopped and the output is at 0 V. */
#define PPY_E_BAD_FRAME 0x01u
#define PPY_E_BAD_RATE 0x02u
#define PPY_E_NOT_CONFIGURED 0x03u
#define PPY_E_NOT_STREAMING 0x04u
#define PPY_E_BUSY 0x05u
#define PPY_E_BAD_SEQUENCE 0x06u
#define PPY_E_WATCHDOG_STOP 0x81u
#define PPY_E_SENSOR_FAULT 0x82u
#define PPY_E_BAD_PARAM 0x07u   /* LOOP_PARAM or LOOP_START; detail the index */
#define PPY_E_LOST 0x08u        /* LOOP_ACK; detail the oldest sequence number held */
#define PPY_E_BUDGET_STOP 0x83u /* the time above v_warn exceeded its budget */
#define PPY_E_LINK_LOSS 0x84u   /* no host frame for link_loss_s */
#define PPY_E_BAD_VALUE 0x09u   /* CAL_SET, TEST_HOLD, SENSE_EVERY; detail the field's offset */
#define PPY_E_FLASH_FAILED 0x0Au /* CAL_SET could not be written and read back */

/* Extension CAL (§15): the calibration record, CAL_SET's body and CAL_INFO's tail. */
typedef struct {
    uint32_t stamp;               /* Unix seconds of the calibration, 0: not known; unchecked */
    int32_t y_zero;               /* the raw reading at the sensor's zero (Y_ZERO_SUM) */
    uint32_t y_pm_per_count;      /* Y_PM_PER_COUNT */
    uint16_t dac_zero_code;       /* DAC_ZERO_CODE */
    uint32_t dac_span_uv;         /* DAC_SPAN_UV */
    int32_t vsense_zero;          /* the voltage sense's raw reading (16 conversions) at 0 V */
    uint32_t vsense_nv_per_count; /* nV at the actuator per count */
    int32_t isense_zero;          /* the current sense's raw reading at 0 A */
    uint32_t isense_na_per_count; /* nA per count */
} ppy_cal_record_t;
#define PPY_CAL_RECORD_LEN 34u
/* The record's checked fields (all but stamp), in offset order: index i is at
 * PPY_CAL_FIELD_OFFSET[i] of CAL_SET's payload, the detail of BAD_VALUE. */
#define PPY_CAL_N_FIELDS 8u
extern const uint8_t PPY_CAL_FIELD_OFFSET[PPY_CAL_N_FIELDS];
typedef struct {
    int64_t lo[PPY_CAL_N_FIELDS], hi[PPY_CAL_N_FIELDS]; /* inclusive */
} ppy_cal_bounds_t;
/* Field i's value (0 ... PPY_CAL_N_FIELDS - 1, offset order). */
int64_t ppy_cal_field(const ppy_cal_record_t *r, unsigned i);
/* 0 if every field is within b, else the CAL_SET offset of the first that is not. */
uint32_t ppy_cal_check(const ppy_cal_record_t *r, const ppy_cal_bounds_t *b);
/* The DAC code for v_uv by the record's zero and span: to nearest, halves away from zero
 * (§15.1); not clamped. */
int64_t ppy_cal_code(const ppy_cal_record_t *r, int32_t v_uv);
/* The record's 34 bytes as CAL_SET and CAL_INFO carry them, little-endian. */
void ppy_cal_record_put(uint8_t out[PPY_CAL_RECORD_LEN], const ppy_cal_record_t *r);
void ppy_cal_record_get(const uint8_t in[PPY_CAL_RECORD_LEN], ppy_cal_record_t *r);

/* CAL_INFO source, features; SENSE origin, flags; HOLD_END reason (§15.1). */
#define PPY_CAL_SOURCE_BUILD 0u
#define PPY_CAL_SOURCE_STORED 1u
#define PPY_CAL_LAYOUT 1u
#define PPY_CAL_FEAT_VOLTAGE 0x01u
#define PPY_CAL_FEAT_CURRENT 0x02u
#define PPY_SENSE_STREAM 1u
#define PPY_SENSE_HOLD 2u
#define PPY_SENSE_NONE ((int32_t)0x80000000u) /* a reading the device does not measure */
#define PPY_SENSE_V_OVERRANGE 0x01u
#define PPY_SENSE_I_OVERRANGE 0x02u
#define PPY_SENSE_STAGE_OFF 0x04u
#define PPY_HOLD_TIME 1u
#define PPY_HOLD_FRAME 2u
#define PPY_HOLD_SILENCE 3u
#define PPY_HOLD_FAULT 4u
#define PPY_HOLD_MAX_MS 5000u
#define PPY_HOLD_SILENCE_US 250000u
#define PPY_HOLD_SENSE_US 10000u
#define PPY_SENSE_EVERY_MAX 1000u

/* Why bytes between two delimiters are not a frame. */
#define PPY_REJ_TOO_LONG (-1)
#define PPY_REJ_COBS (-2)
#define PPY_REJ_SHORT (-3)
#define PPY_REJ_CRC (-4)
#define PPY_REJ_UNKNOWN (-5) /* CRC good, unknown type */
#define PPY_REJ_LENGTH (-6)  /* CRC good, wrong length for its type */

typedef struct {
    uint8_t version;
    uint8_t firmware[3]; /* major, minor, patch */
    uint8_t serial[PPY_SERIAL_LEN]; /* ASCII, NUL-padded */
    uint32_t max_rate_hz;
    int32_t v_min_uv;
    int32_t v_max_uv;
    uint32_t y_pm_per_count; /* displacement per sensor count, picometres */
} ppy_identity_t;

typedef struct {
    uint32_t seq;
    uint64_t t_us;  /* device time since sample 0 */
    int32_t y;      /* sensor counts */
    int32_t v_uv;   /* voltage held over the interval ending at this sample */
    uint16_t status;
} ppy_sample_t;

typedef struct {
    uint8_t type;
    union {
        uint8_t version;                       /* HELLO */
        uint32_t period_us;                    /* CONFIGURE */
        struct {
            uint32_t seq;
            int32_t v_uv;
        } set;                                 /* SET_VOLTAGE */
        uint32_t nonce;                        /* HEARTBEAT, HEARTBEAT_ECHO */
        ppy_identity_t id;                     /* ID */
        uint8_t ack_of;                        /* ACK */
        ppy_sample_t sample;                   /* SAMPLE */
        struct {
            uint8_t code;
            uint8_t about;
            uint32_t detail;
        } error;                               /* ERROR */
        struct {
            uint16_t index;
            double value;
        } param;                               /* LOOP_PARAM */
        struct {
            uint32_t next;
            uint8_t resend;
        } loop_ack;                            /* LOOP_ACK */
        struct {
            uint32_t caps;
            uint32_t ring_samples;
            uint32_t max_loop_rate_hz;
            uint16_t n_params;
        } caps;                                /* CAPS_INFO */
        struct {
            ppy_sample_t s;                    /* v_uv: applied from this tick on */
            float theta[4];                    /* LOOP_SAMPLE_EST only: â1, â2, b̂1, b̂2 */
            float trace_p;
        } loop;                                /* LOOP_SAMPLE, LOOP_SAMPLE_EST */
        ppy_cal_record_t cal_set;              /* CAL_SET */
        struct {
            int32_t v_uv;
            uint32_t ms;
        } hold;                                /* TEST_HOLD */
        uint16_t every;                        /* SENSE_EVERY */
        struct {
            uint8_t source, layout, features;
            uint32_t seq;
            ppy_cal_record_t rec;
        } cal_info;                            /* CAL_INFO */
        struct {
            uint8_t origin;
            uint32_t seq, elapsed_us;
            uint16_t dac_code;
            int32_t v_cmd_uv, v_sense_uv, i_sense_ua;
            uint8_t flags;
        } sense;                               /* SENSE */
        struct {
            uint8_t reason, about;
            uint32_t elapsed_us;
        } hold_end;                            /* HOLD_END */
        struct {
            uint8_t state;                     /* 0 not looping, 1 looping, 2 ended */
            uint8_t reason;                    /* PPY_LOOP_END_* */
            uint32_t oldest, next;
            uint32_t link_loss_ms;
        } status;                              /* LOOP_STATUS */
    } u;
} ppy_frame_t;

/* CRC-32C (Castagnoli): reflected poly 0x82F63B78, init and xorout 0xFFFFFFFF;
 * ppy_crc32c("123456789", 9) == 0xE3069283. */
uint32_t ppy_crc32c(const uint8_t *data, size_t len);

/* COBS-encode len bytes (no delimiter); returns the length written, 0 if cap is too small. */
size_t ppy_cobs_encode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);
/* Decode COBS bytes (no delimiter); returns the decoded length or -1 if invalid or too big. */
long ppy_cobs_decode(const uint8_t *in, size_t len, uint8_t *out, size_t cap);

/* Payload length (type byte included) of a frame type, -1 if unknown. */
int ppy_payload_len(uint8_t type);
/* Write a frame's payload; returns its length (0 for an unknown type). */
size_t ppy_frame_payload(const ppy_frame_t *f, uint8_t out[PPY_MAX_PAYLOAD]);
/* Encode a frame for the wire, trailing 0x00 included; returns the length (0: unknown type). */
size_t ppy_frame_encode(const ppy_frame_t *f, uint8_t out[PPY_MAX_WIRE]);
/* Decode one frame from its COBS bytes (no delimiter): 0, or a PPY_REJ_* code. For
 * PPY_REJ_UNKNOWN / PPY_REJ_LENGTH, *bad_type and *bad_len say what came (may be NULL). */
int ppy_frame_decode(const uint8_t *enc, size_t len, ppy_frame_t *f, uint8_t *bad_type,
                     size_t *bad_len);

/* Stream decoder: feed received bytes one at a time. */
typedef struct {
    uint8_t buf[PPY_MAX_ENCODED];
    size_t n;
    int overflow;
    uint8_t bad_type; /* of the last PPY_REJ_UNKNOWN / PPY_REJ_LENGTH */
    size_t bad_len;
} ppy_rx_t;

void ppy_rx_init(ppy_rx_t *rx);
/* 1: *out holds a frame; 0: nothing yet; < 0: a PPY_REJ_* reject ended at this byte. */
int ppy_rx_push(ppy_rx_t *rx, uint8_t byte, ppy_frame_t *out);

/* The device. Time is a free-running 32-bit µs counter that may wrap. */
typedef struct {
    ppy_identity_t id;
    uint32_t period_us; /* 0 until CONFIGURE */
    int streaming;
    uint32_t seq;       /* of the next sample */
    uint64_t t_us;
    uint32_t last_tick_us;
    int32_t dac_uv;
    int clamped;
    int answered;
    uint32_t last_answer;
    uint32_t last_cmd_us;
    int wd_tripped;
    int rx_error;
    int ticked;         /* a sample has been taken since START */
} ppy_device_t;

void ppy_device_init(ppy_device_t *d, const ppy_identity_t *id);
/* A valid frame from the host; 1 if *out holds the answer to send. */
int ppy_device_on_frame(ppy_device_t *d, uint32_t now_us, const ppy_frame_t *in, ppy_frame_t *out);
/* A frame that failed CRC or framing (noted in the next sample's status). */
void ppy_device_on_bad_frame(ppy_device_t *d);
/* A frame with a good CRC but an unknown type or wrong length; 1 if *out holds an ERROR. */
int ppy_device_on_malformed(ppy_device_t *d, uint8_t type, size_t len, ppy_frame_t *out);
/* One received byte through the stream decoder into the device; 1 if *out must be sent. */
int ppy_device_rx_byte(ppy_device_t *d, ppy_rx_t *rx, uint8_t byte, uint32_t now_us,
                       ppy_frame_t *out);
/* The watchdog: call it from the main loop as often as possible. 1 if *out (a fatal ERROR,
 * streaming stopped) must be sent. */
int ppy_device_service(ppy_device_t *d, uint32_t now_us, ppy_frame_t *out);
/* The sample instant (y: the sensor reading taken now). 1 if *out (the SAMPLE, or the fatal
 * ERROR of the watchdog) must be sent; 0 when not streaming. */
int ppy_device_tick(ppy_device_t *d, uint32_t now_us, int32_t y, int overrange, ppy_frame_t *out);
/* Set the sequence number of the next sample, as if that many ticks had passed unseen. For
 * the shared test vectors (the wrap of the sequence number); a board never needs it. */
void ppy_device_seek_seq(ppy_device_t *d, uint32_t seq);
/* A fault the board detected: stop, 0 V; *out is the fatal ERROR (code | 0x80) to send. */
void ppy_device_fault(ppy_device_t *d, uint8_t code, uint32_t detail, ppy_frame_t *out);

/* What the DAC must output now, µV. */
int32_t ppy_device_dac_uv(const ppy_device_t *d);
int ppy_device_streaming(const ppy_device_t *d);
uint32_t ppy_device_period_us(const ppy_device_t *d);

#ifdef __cplusplus
}
#endif

#endif /* PPY_PROTOCOL_H */
