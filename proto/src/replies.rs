//! The replies of an `EvaluateStream` call as a worker sends them: every result ready when the
//! client's transport asks for the next message goes into one reply, so that a worker with many
//! threads does not pay, nor make its master pay, a message per result. The worker's service and
//! the simulated workers of `modbots bench-cluster` both reply this way, so the benchmark's
//! master receives the messages a real cluster would send it.

use crate::pb;
use std::pin::Pin;
use std::task::{Context, Poll};
use tokio::sync::mpsc;
use tokio_stream::Stream;
use tonic::Status;

/// The most results one reply carries.
const MAX_RESULTS_PER_REPLY: usize = 1024;

/// Where a call's results go. Unbounded: a call has at most the jobs it sent outstanding, so an
/// evaluation never waits on a slow client. An error ends the replies after the results sent
/// before it.
pub type ResultSender = mpsc::UnboundedSender<Result<pb::EvalResult, Status>>;

/// The replies of one `EvaluateStream` call, read from the results sent on its
/// [`ResultSender`]; they end when every sender has gone, or after an error.
pub struct Replies {
    results: mpsc::UnboundedReceiver<Result<pb::EvalResult, Status>>,
    /// An error received with results, sent after them.
    error: Option<Status>,
}

impl Replies {
    /// A call's sender and its replies.
    pub fn channel() -> (ResultSender, Replies) {
        let (tx, rx) = mpsc::unbounded_channel();
        (
            tx,
            Replies {
                results: rx,
                error: None,
            },
        )
    }
}

impl Stream for Replies {
    type Item = Result<pb::EvaluateReply, Status>;

    fn poll_next(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = self.get_mut();
        if this.error.is_none() {
            let mut ready = Vec::new();
            if std::task::ready!(
                this.results
                    .poll_recv_many(cx, &mut ready, MAX_RESULTS_PER_REPLY)
            ) == 0
            {
                return Poll::Ready(None);
            }
            let mut results = Vec::with_capacity(ready.len());
            for r in ready {
                match r {
                    Ok(result) => results.push(result),
                    Err(status) => {
                        this.error = Some(status);
                        break;
                    }
                }
            }
            if !results.is_empty() {
                return Poll::Ready(Some(Ok(pb::EvaluateReply { results })));
            }
        }
        // An error, alone or after the results before it: it ends the replies.
        this.results.close();
        Poll::Ready(this.error.take().map(Err))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio_stream::StreamExt;

    fn result(id: &str) -> pb::EvalResult {
        pb::EvalResult {
            job_id: id.into(),
            ..Default::default()
        }
    }

    fn ids(reply: &pb::EvaluateReply) -> Vec<&str> {
        reply.results.iter().map(|r| r.job_id.as_str()).collect()
    }

    /// Results sent before the replies are read travel as one reply, in the order sent; later
    /// ones as the next; the replies end when the senders are gone.
    #[tokio::test]
    async fn results_ready_together_go_as_one_reply() {
        let (tx, mut replies) = Replies::channel();
        for id in ["a", "b", "c"] {
            tx.send(Ok(result(id))).unwrap();
        }
        assert_eq!(
            ids(&replies.next().await.unwrap().unwrap()),
            ["a", "b", "c"]
        );
        tx.send(Ok(result("d"))).unwrap();
        assert_eq!(ids(&replies.next().await.unwrap().unwrap()), ["d"]);
        drop(tx);
        assert!(replies.next().await.is_none());
    }

    /// A reply carries at most [`MAX_RESULTS_PER_REPLY`] results.
    #[tokio::test]
    async fn a_reply_is_bounded() {
        let (tx, mut replies) = Replies::channel();
        for i in 0..MAX_RESULTS_PER_REPLY + 3 {
            tx.send(Ok(result(&i.to_string()))).unwrap();
        }
        drop(tx);
        let first = replies.next().await.unwrap().unwrap();
        assert_eq!(first.results.len(), MAX_RESULTS_PER_REPLY);
        let second = replies.next().await.unwrap().unwrap();
        assert_eq!(ids(&second), ["1024", "1025", "1026"]);
        assert!(replies.next().await.is_none());
    }

    /// An error ends the replies after the results sent before it; results after it are not
    /// sent.
    #[tokio::test]
    async fn an_error_ends_the_replies_after_the_results_before_it() {
        let (tx, mut replies) = Replies::channel();
        tx.send(Ok(result("a"))).unwrap();
        tx.send(Err(Status::invalid_argument("bad job"))).unwrap();
        tx.send(Ok(result("b"))).unwrap();
        assert_eq!(ids(&replies.next().await.unwrap().unwrap()), ["a"]);
        let e = replies.next().await.unwrap().unwrap_err();
        assert_eq!(e.message(), "bad job");
        assert!(replies.next().await.is_none());
        assert!(tx.send(Ok(result("c"))).is_err(), "the channel is closed");
    }
}
